"""Memory and per-frame cost of the streaming monitor over a one-hour stream at 30 Hz.

A simulated robot repeats a four-action task (reach, grasp, carry, place:
10 s per cycle) for an hour: 108,000 sensor-only observations fed to a
Monitor with two cheap detectors. Reports the memory the monitor holds
(tracemalloc, Python allocations, measured after the monitor was built) and
the process's peak RSS at 10 and at 60 minutes, and the median cost of one
``Monitor.step`` against a baseline loop that calls the same detectors
directly, in the same process.

    python benchmarks/monitor_memory.py [--minutes 60] [--fps 30] [--max-actions 5000]

Everything the monitor holds is bounded by construction (timeline capacity,
incremental per-action summaries) except the list of finished action
reports, which grows by one report per action up to ``max_actions``; run
with a small ``--max-actions`` to see the flat curve.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time
import tracemalloc
from collections.abc import Iterator
from typing import Any, ClassVar

import numpy as np

from taskmon.detectors.contract import Calibration, Detector, FrameContext, Score, Threshold
from taskmon.detectors.frames import FrameLoop
from taskmon.features.cache import FeatureCache
from taskmon.monitor.monitor import Monitor
from taskmon.observation import Observation
from taskmon.task.model import TaskModel
from taskmon.tracking.timeline import TimelineTracker

CYCLE = ((0, 3.0), (1, 1.5), (2, 3.5), (3, 2.0))  # (action id, seconds)


def task() -> TaskModel:
    return TaskModel.model_validate({
        "schema_version": 1, "task": "bench_carry", "robot": {"name": "bench", "urdf": "bundled:mobile_manipulator"},
        "modalities": ["wrench", "gripper", "joints"],
        "actions": [{"id": 0, "name": "reach"}, {"id": 1, "name": "grasp"}, {"id": 2, "name": "carry"},
                    {"id": 3, "name": "place"}],
        "failure_modes": [{"name": "drop", "class_id": 1, "actions": ["carry"], "description": "dropped",
                           "signatures": ["weight"]}],
        "detectors": [{"type": "bench_weight", "name": "weight"}, {"type": "bench_gripper", "name": "grip"}],
    })


class WeightDetector(Detector):
    name: ClassVar[str] = "bench_weight"
    modalities: ClassVar[tuple[str, ...]] = ("wrench",)

    def score_frame(self, context: FrameContext) -> Score | None:
        expected = -10.0 if context.action.id == 2 else 0.0
        return Score(abs(float(context.observation.wrench[2]) - expected) / 0.3)


class GripperDetector(Detector):
    name: ClassVar[str] = "bench_gripper"
    modalities: ClassVar[tuple[str, ...]] = ("gripper",)

    def score_frame(self, context: FrameContext) -> Score | None:
        closed = context.action.id in (1, 2)
        return Score(abs(float(context.observation.gripper) - (0.5 if closed else -0.5)))


def detectors(model: TaskModel) -> list[Detector]:
    out: list[Detector] = [WeightDetector(model, instance_name="weight"), GripperDetector(model, instance_name="grip")]
    for d in out:
        d.calibration = Calibration(Threshold(3.0, 2.0))
    return out


def stream(minutes: float, fps: float, seed: int = 0) -> Iterator[Observation]:
    """Observations generated on the fly, so the stream itself holds no memory."""
    rng = np.random.default_rng(seed)
    period = sum(d for _, d in CYCLE)
    bounds = np.cumsum([0.0] + [d for _, d in CYCLE])
    n = int(minutes * 60 * fps)
    joints = np.zeros(7)
    for i in range(n):
        t = i / fps
        phase = t % period
        k = int(np.searchsorted(bounds, phase, side="right") - 1)
        action = CYCLE[min(k, len(CYCLE) - 1)][0]
        wrench = rng.normal(0.0, 0.3, 6)
        if action == 2:
            wrench[2] -= 10.0
        gripper = 0.5 if action in (1, 2) else -0.5
        yield Observation(time=t, index=i, wrench=wrench, gripper=gripper, joint_positions=joints,
                          action_id=action, sensor_times={"wrench": t, "gripper": t, "joint_positions": t})


def rss_peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def memory_run(minutes: float, fps: float, max_actions: int) -> dict[str, Any]:
    model = task()
    monitor = Monitor(model, detectors(model), trial_name="bench", max_actions=max_actions)
    checkpoints = {int(10 * 60 * fps): "10 min", int(minutes * 60 * fps): f"{minutes:g} min"}
    found: dict[str, Any] = {}
    tracemalloc.start()
    base, _ = tracemalloc.get_traced_memory()
    count = 0
    for obs in stream(minutes, fps):
        monitor.step(obs)
        count += 1
        if count in checkpoints:
            current, peak = tracemalloc.get_traced_memory()
            found[checkpoints[count]] = {"frames": count, "held_mib": (current - base) / 2**20,
                                         "traced_peak_mib": (peak - base) / 2**20, "rss_peak_mib": rss_peak_mib(),
                                         "actions": len(monitor._actions)}
    report = monitor.finish()
    tracemalloc.stop()
    found["report"] = {"timeline_samples": len(report.scores.times), "frames_per_sample": report.scores.frames_per_sample,
                       "actions": len(report.actions), "json_mib": len(report.model_dump_json()) / 2**20}
    return found


def timing_run(minutes: float, fps: float) -> dict[str, float]:
    model = task()
    monitor = Monitor(model, detectors(model), trial_name="bench")
    plain = detectors(model)
    loop = FrameLoop(model, FeatureCache(model), TimelineTracker(model))
    loop.reset()
    monitor_cost: list[float] = []
    baseline_cost: list[float] = []
    for obs in stream(minutes, fps):
        start = time.perf_counter()
        monitor.step(obs)
        monitor_cost.append(time.perf_counter() - start)
        start = time.perf_counter()  # baseline: the same detectors called directly, no monitor around them
        context = loop.step(obs)
        for d in plain:
            d.score(context)
        loop.end_frame()
        baseline_cost.append(time.perf_counter() - start)
    monitor.finish()
    m, b = statistics.median(monitor_cost) * 1e6, statistics.median(baseline_cost) * 1e6
    return {"monitor_step_us": m, "baseline_us": b, "ratio": m / b}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=60.0)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--timing-minutes", type=float, default=10.0,
                        help="length of the separate timing run (no tracemalloc overhead)")
    parser.add_argument("--max-actions", type=int, default=5000,
                        help="Monitor(max_actions=...): action reports kept (the one thing that grows with the run)")
    args = parser.parse_args()
    print(f"max_actions = {args.max_actions}")
    memory = memory_run(args.minutes, args.fps, args.max_actions)
    for label in (k for k in memory if k != "report"):
        row = memory[label]
        print(f"{label:>7}: {row['frames']:7d} frames  monitor holds {row['held_mib']:6.2f} MiB "
              f"(traced peak {row['traced_peak_mib']:6.2f} MiB)  process peak RSS {row['rss_peak_mib']:7.1f} MiB  "
              f"actions kept {row['actions']}")
    labels = [k for k in memory if k != "report"]
    if len(labels) == 2:
        first, last = memory[labels[0]], memory[labels[1]]
        print(f"held memory ratio {labels[1]} / {labels[0]}: {last['held_mib'] / max(first['held_mib'], 1e-9):.2f}")
    r = memory["report"]
    print(f"report: {r['timeline_samples']} timeline samples ({r['frames_per_sample']} frames each), "
          f"{r['actions']} actions, {r['json_mib']:.1f} MiB of JSON")
    timing = timing_run(args.timing_minutes, args.fps)
    print(f"per-frame cost (median over {int(args.timing_minutes * 60 * args.fps)} frames): Monitor.step "
          f"{timing['monitor_step_us']:.1f} us, baseline (detectors called directly) {timing['baseline_us']:.1f} us, "
          f"ratio {timing['ratio']:.2f}")


if __name__ == "__main__":
    main()
