"""How fast the simulator writes trials: frames per second, median of repeated runs.

Usage: python benchmarks/simulate_speed.py [--task bookshelf_place] [--trials 20] [--repeats 3]
       [--workers 2] [--size 320x240]

Reports, for the same trials:
- write: ``simulate_dataset`` (render, encode mp4, write every file), with ``--workers`` processes;
- render: ``simulate_trial`` in memory, one process;
- sensors: ``simulate_trial(video=False)`` (no images), one process;
- baseline: encoding the same number of frames of a fixed image with ``write_trial``'s mp4v writer,
  one process: the floor any video-writing simulator pays; ratios are against it.
and the projected wall time of the issue's target, 100 trials x 150 frames, at the measured write rate.
The machine may be shared: compare ratios, which are measured back to back in this process, and the
frames per CPU-second (this process and its workers), which other processes' load barely changes; the
projection for two idle cores divides the target's frames by twice that rate.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np


def main(argv: list[str] | None = None) -> int:
    from taskmon.simulator import simulate_dataset, simulate_trial
    from taskmon.simulator.dataset import plan_outcomes, trial_rng
    from taskmon.task import load_task

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="bookshelf_place")
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--size", default="320x240")
    args = p.parse_args(argv)
    w, h = (int(v) for v in args.size.split("x"))
    task = load_task(args.task)
    outcomes = plan_outcomes(task, args.trials, 0, 0.5)
    simulate_trial(task, 0, None, size=(w, h))  # warm-up: imports, texture bank

    def cpu() -> float:
        own = resource.getrusage(resource.RUSAGE_SELF)
        kids = resource.getrusage(resource.RUSAGE_CHILDREN)
        return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime

    def timed(fn) -> tuple[float, float, int]:
        start, start_cpu = time.perf_counter(), cpu()
        frames = fn()
        return time.perf_counter() - start, cpu() - start_cpu, frames

    def write_run() -> int:
        with tempfile.TemporaryDirectory() as tmp:
            return simulate_dataset(task, args.trials, 0, Path(tmp), size=(w, h), workers=args.workers)["frames"]

    def render_run(video: bool) -> int:
        return sum(simulate_trial(task, trial_rng(0, i), outcomes[i], size=(w, h), video=video).n_frames
                   for i in range(args.trials))

    n_frames = render_run(False)
    image = np.random.default_rng(0).integers(0, 255, size=(h, w, 3), dtype=np.uint8)

    def baseline_run() -> int:
        with tempfile.TemporaryDirectory() as tmp:
            writer = cv2.VideoWriter(str(Path(tmp) / "v.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (w, h))
            for k in range(n_frames):
                writer.write(cv2.cvtColor(np.roll(image, k, axis=1), cv2.COLOR_RGB2BGR))
            writer.release()
        return n_frames

    runs: dict[str, list[float]] = {"write": [], "render": [], "sensors": [], "baseline": []}
    cpu_runs: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(args.repeats):
        for name, fn in (("baseline", baseline_run), ("write", write_run), ("render", lambda: render_run(True)),
                         ("sensors", lambda: render_run(False))):
            seconds, cpu_seconds, frames = timed(fn)
            runs[name].append(frames / seconds)
            cpu_runs[name].append(frames / max(cpu_seconds, 1e-9))
    print(f"task {args.task}: {args.trials} trials, {n_frames} frames at {w}x{h}, median of {args.repeats} runs")
    base = statistics.median(runs["baseline"])
    for name, label in (("write", f"write ({args.workers} processes)"), ("render", "render (1 process)"),
                        ("sensors", "sensors only (1 process)"), ("baseline", "baseline mp4 encode (1 process)")):
        fps = statistics.median(runs[name])
        cpu_fps = statistics.median(cpu_runs[name])
        print(f"  {label:34s} {fps:7.0f} frames/s wall  {fps / base:5.2f} x baseline  "
              f"{cpu_fps:7.0f} frames per CPU-second")
    write_fps = statistics.median(runs["write"])
    write_cpu = statistics.median(cpu_runs["write"])
    print(f"  100 trials x 150 frames: {15000 / write_fps:.1f} s at the measured wall rate with {args.workers} "
          f"processes; {15000 / (2 * write_cpu):.1f} s projected on two idle cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
