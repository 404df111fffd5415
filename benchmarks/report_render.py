"""Render time of a trial's report (HTML and annotated video) as a ratio of the time to monitor that trial.

    python benchmarks/report_render.py [--task bookshelf_place ...] [--size 320x240] [--repeats 3]
    python benchmarks/report_render.py --models taskmon_demo/models --task bookshelf_place \\
        --trial taskmon_demo/data/trial_0002

Per trial: the median over ``--repeats`` of monitoring it (``monitor_trial``), of writing report.html and
of writing the annotated video (H.264 through PyAV, the default, and VP9 / VP8 WebM for comparison), in the
same process; the
ratios render / monitor; and the bytes of the page and the video (the issue asks < 5 MB for a 10 s
320x240 trial). Without ``--models`` the trials are simulated with a failure (fixed seeds) and monitored
by the ``expectations`` detector only, which needs no fitting: the cheapest monitoring, so the ratio is
the worst case; with ``--models`` the fitted detectors run. With the real fixtures present
(../shared/fixtures/real/fino_net) a real camera recording is rendered too. Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from taskmon_plugins.expectations import ExpectationDetector

from taskmon.monitor.offline import monitor_trial
from taskmon.report.html import write_html
from taskmon.report.model import Artifact
from taskmon.report.video import write_annotated_video
from taskmon.task import load_task
from taskmon.trial.layouts import load_trial
from taskmon.trial.trial import FrameSource, Trial

REAL = Path(__file__).resolve().parents[1] / ".." / "shared" / "fixtures" / "real" / "fino_net"


def median_seconds(work, repeats: int) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        work()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def measure(task, detectors, trial: Trial, repeats: int) -> dict[str, object]:  # type: ignore[no-untyped-def]
    report = monitor_trial(task, detectors, trial)
    monitor_s = median_seconds(lambda: monitor_trial(task, detectors, trial), repeats)
    out: dict[str, object] = {"trial": trial.name, "frames": trial.n_frames,
                              "seconds": round(float(trial.frame_times[-1] - trial.frame_times[0]), 3),
                              "size": list(trial.frames[0].shape[1::-1]) if trial.frames is not None else None,
                              "verdict": report.verdict, "monitor_s": round(monitor_s, 4)}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for codec in ("h264", "vp9", "vp8"):
            path = folder / f"annotated_{codec}{'.mp4' if codec == 'h264' else '.webm'}"
            seconds = median_seconds(lambda path=path, codec=codec: write_annotated_video(report, trial, path, codec=codec),
                                     repeats)
            out[f"video_{codec}_s"] = round(seconds, 4)
            out[f"video_{codec}_bytes"] = path.stat().st_size
        (folder / "annotated.mp4").write_bytes((folder / "annotated_h264.mp4").read_bytes())
        report.artifacts.append(Artifact(kind="video", path="annotated.mp4"))
        out["html_s"] = round(median_seconds(lambda: write_html(report, trial, folder), repeats), 4)
        out["html_bytes"] = (folder / "report.html").stat().st_size
    out["report_bytes"] = out["html_bytes"] + out["video_h264_bytes"]  # type: ignore[operator]
    render_s = out["html_s"] + out["video_h264_s"]  # type: ignore[operator]
    out["render_ms_per_frame"] = round(render_s / trial.n_frames * 1000.0, 3)
    out["monitor_ms_per_frame"] = round(monitor_s / trial.n_frames * 1000.0, 3)
    out["render_over_monitor"] = round(render_s / monitor_s, 3)
    out["html_over_monitor"] = round(out["html_s"] / monitor_s, 3)  # type: ignore[operator]
    out["vp9_over_h264_s"] = round(out["video_vp9_s"] / out["video_h264_s"], 3)  # type: ignore[operator]
    per_10s = out["report_bytes"] * 10.0 / max(out["seconds"], 1e-9)  # type: ignore[operator]
    out["bytes_per_10s"] = int(per_10s)
    return out


def real_trial(task) -> Trial | None:  # type: ignore[no-untyped-def]
    """FINO-Net's failed put-in execution (224x224, about 10 fps), cut into the task's actions evenly."""
    import cv2

    path = REAL / "put_in_f.gif"
    if not path.exists():
        return None
    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, image = capture.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
    capture.release()
    n = len(frames)
    ids = [a.id for a in task.actions]
    actions = np.array([ids[min(i * len(ids) // n, len(ids) - 1)] for i in range(n)])
    return Trial(name="fino_put_in_f", frame_times=np.arange(n) / 10.0, actions=actions,
                 frames=FrameSource.from_array(np.stack(frames)), streams={})


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", action="append", default=None, help="bundled simulated task (repeat)")
    parser.add_argument("--size", default="320x240", help="simulated camera size, WxH")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--models", type=Path, default=None, help="fitted models of the (one) task")
    parser.add_argument("--trial", type=Path, action="append", default=None, help="with --models: trial folders")
    args = parser.parse_args(argv)
    tasks = args.task or ["bookshelf_place"]
    rows = []
    if args.models is not None:
        from taskmon.pipeline.models import load_models

        task = load_task(tasks[0])
        models = load_models(args.models, task)
        for path in args.trial or []:
            rows.append({"task": task.task, **measure(task, models.detectors, load_trial(path), args.repeats)})
    else:
        from taskmon.simulator import simulate_trial, simulated_failures

        w, h = (int(v) for v in args.size.lower().split("x"))
        for name in tasks:
            task = load_task(name)
            failure = simulated_failures(task)[0]
            trial = simulate_trial(task, 7, failure=failure, size=(w, h), name=f"{name}_{failure}")
            rows.append({"task": name, "failure": failure,
                         **measure(task, [ExpectationDetector(task)], trial, args.repeats)})
    task = load_task(tasks[0])
    real = real_trial(task)
    if real is not None:
        rows.append({"task": task.task, "real": "fino_net/put_in_f.gif",
                     **measure(task, [ExpectationDetector(task)], real, args.repeats)})
    json.dump({"rows": rows, "limit_bytes_per_10s": 5 * 1024 * 1024}, sys.stdout, indent=1)
    print()
    too_big = [r["trial"] for r in rows if r["bytes_per_10s"] > 5 * 1024 * 1024]
    if too_big:
        print(f"over 5 MB per 10 s: {', '.join(too_big)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
