"""Online cost of the motion pipeline at 320x240: per-stage medians, pipelined throughput, verdict latency.

Stages per frame: optical flow (DIS), robot body mask and expected body
flow (URDF projection), registration (similarity fit to the flow; and
Fourier-Mellin for comparison), expected camera motion (kinematics), the
detectors e_c, e_b, e_o (small probabilistic U-Net, A=5, B=4, M=1: five
predictions in one batch), the motion expectation, and the fusion.

Pipelining: process 1 computes flow, body and registration; process 2 the
kinematics, detectors and fusion (what an online monitor would do on two
cores). Throughput is measured with frames released as fast as the
pipeline takes them; latency with frames released at 30 fps (camera time
to verdict).

The thesis pipeline is run on the same frames for the speed-up ratio:
TV-L1 flow when cv2.optflow exists (else Farneback stands in, and the
report says so), Fourier-Mellin registration, the body's expected flow from
optical flow of a per-frame rendering of the body, and the thesis U-Net
(64x64 input, filters 32-192) with M = 10.

    python benchmarks/motion_online.py [--frames 120] [--data DATASET]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def load_frames(data: Path | None, n: int):  # type: ignore[no-untyped-def]
    from taskmon.trial.layouts import find_trials, load_trial

    if data is None:
        tmp = Path(tempfile.mkdtemp(prefix="motion_online_"))
        subprocess.run([sys.executable, "-m", "taskmon", "simulate", "--task", "bookshelf_place", "--trials", "2", "--seed", "3",
                        "--out", str(tmp), "--workers", "1"], check=True, capture_output=True)
        data = tmp
    trial = load_trial(find_trials(data)[0])
    from taskmon.observation import observations_from_trial

    return list(observations_from_trial(trial))[:n], trial


def build(task, fitted_trial):  # type: ignore[no-untyped-def]
    from taskmon_plugins.motion.body_residual import BodyResidualDetector
    from taskmon_plugins.motion.camera_residual import CameraResidualDetector
    from taskmon_plugins.motion.flow_prediction import FlowPredictionDetector
    from taskmon_plugins.motion.motion_expectation import MotionExpectationDetector
    from taskmon_plugins.motion.punet import ProbabilisticUNet

    eo = FlowPredictionDetector(task, {"variant": "masked"})
    eo.net = ProbabilisticUNet(eo.network_config).eval()  # timing only: untrained weights cost the same
    me = MotionExpectationDetector(task)
    me.fit([fitted_trial])
    return [CameraResidualDetector(task), BodyResidualDetector(task), eo, me]


PRODUCER_FEATURES = ("flow", "body", "registration")


def producer(task_name: str, observations, queue, pace_s: float) -> None:  # type: ignore[no-untyped-def]
    import torch

    torch.set_num_threads(1)
    from taskmon.detectors.frames import FrameLoop
    from taskmon.features.cache import FeatureCache
    from taskmon.task import load_task
    from taskmon.tracking.timeline import TimelineTracker

    task = load_task(task_name)
    cache = FeatureCache(task, PRODUCER_FEATURES)
    loop = FrameLoop(task, cache, TimelineTracker(task))
    loop.reset()
    start = time.perf_counter()
    for i, obs in enumerate(observations):
        release = start + i * pace_s
        while time.perf_counter() < release:
            time.sleep(0.0005)
        captured = max(release, time.perf_counter()) if pace_s else time.perf_counter()
        loop.step(obs)
        values = {n: cache.get(n) for n in PRODUCER_FEATURES}
        loop.end_frame()
        flow = values["flow"]
        if flow is not None:  # ship compactly: the flow as float16, without the previous frame
            flow.previous_grey = None
            flow.flow = None if flow.flow is None else flow.flow.astype(np.float16)
        queue.put((i, captured, values))
    queue.put(None)


def consumer_loop(task, detectors, observations, queue) -> tuple[list[float], float, float]:  # type: ignore[no-untyped-def]
    from taskmon.detectors.frames import FrameLoop
    from taskmon.features.cache import FeatureCache
    from taskmon.monitor.fusion import FusionConfig, fuse
    from taskmon.tracking.timeline import TimelineTracker

    needed = {"expected_camera_motion", *PRODUCER_FEATURES}
    cache = FeatureCache(task, needed)
    loop = FrameLoop(task, cache, TimelineTracker(task))
    loop.reset()
    for d in detectors:
        d.reset()
    fusion = FusionConfig.from_task(task, detectors)
    latencies, first, last = [], None, None
    while True:
        item = queue.get()
        if item is None:
            break
        i, captured, values = item
        if first is None:
            first = time.perf_counter()
        obs = observations[i]
        action = loop.track(obs)
        ctx = loop.context(obs, action)
        for name, value in values.items():
            if name == "flow" and value is not None and value.flow is not None:
                value.flow = value.flow.astype(np.float32)
            cache._values[name] = value  # the producer's values stand in for computing them here
        normalised = {}
        for d in detectors:
            s = d.calibrated(d.score_frame(ctx), action.id)
            normalised[d.instance_name] = float("nan") if s is None else s.normalised
        fuse(normalised, fusion)
        loop.end_frame()
        last = time.perf_counter()
        latencies.append(last - captured)
    return latencies, first or 0.0, last or 0.0


def pipelined(task, detectors, observations, pace_s: float) -> dict:  # type: ignore[no-untyped-def]
    ctx = mp.get_context("fork")
    queue = ctx.Queue(maxsize=8)
    proc = ctx.Process(target=producer, args=(task.task, observations, queue, pace_s))
    start = time.perf_counter()
    proc.start()
    latencies, first, last = consumer_loop(task, detectors, observations, queue)
    proc.join()
    wall = time.perf_counter() - start
    n = len(latencies)
    return {"frames": n, "fps": (n - 1) / max(last - first, 1e-9), "wall_s": wall,
            "latency_median_ms": 1000 * statistics.median(latencies),
            "latency_p95_ms": 1000 * float(np.percentile(latencies, 95))}


def stage_times(task, detectors, observations, thesis: bool = False) -> dict[str, float]:  # type: ignore[no-untyped-def]
    """Median ms per stage, one process (sequential)."""
    from taskmon.detectors.frames import FrameLoop
    from taskmon.features.cache import FeatureCache
    from taskmon.monitor.fusion import FusionConfig, fuse
    from taskmon.tracking.timeline import TimelineTracker

    cache = FeatureCache(task, ["flow", "body", "registration", "expected_camera_motion"])
    loop = FrameLoop(task, cache, TimelineTracker(task))
    loop.reset()
    for d in detectors:
        d.reset()
    fusion = FusionConfig.from_task(task, detectors)
    times: dict[str, list[float]] = {}
    cpu: dict[str, list[float]] = {}

    def timed(name: str, fn):  # type: ignore[no-untyped-def]
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        times.setdefault(name, []).append(1000 * (time.perf_counter() - t))
        cpu.setdefault(name, []).append(1000 * (time.process_time() - c))
        return out

    for obs in observations:
        total, total_cpu = time.perf_counter(), time.process_time()
        action = loop.track(obs)
        ctx = loop.context(obs, action)
        for feature in ("flow", "body", "registration", "expected_camera_motion"):
            timed(feature, lambda f=feature: cache.get(f))
        normalised = {}
        for d in detectors:
            s = timed(d.instance_name, lambda d=d, c=ctx, a=action: d.calibrated(d.score_frame(c), a.id))
            normalised[d.instance_name] = float("nan") if s is None else s.normalised
        timed("fusion", lambda n=normalised: fuse(n, fusion))
        loop.end_frame()
        times.setdefault("total", []).append(1000 * (time.perf_counter() - total))
        cpu.setdefault("total", []).append(1000 * (time.process_time() - total_cpu))
    wall = {k: round(statistics.median(v[2:] or v), 2) for k, v in times.items()}
    return {"wall": wall, "cpu": {k: round(statistics.median(v[2:] or v), 2) for k, v in cpu.items()}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    from taskmon_plugins.motion.flow import tvl1_available

    from taskmon.task import load_task

    task = load_task("bookshelf_place")
    observations, trial = load_frames(args.data, args.frames)
    detectors = build(task, trial)
    from taskmon_plugins.motion.memo import MEMO

    MEMO.clear()
    MEMO.budget = 0  # time the real work: no reuse of what build() computed on the same frames
    result: dict = {"frames": len(observations), "size": list(observations[0].frame.shape[:2][::-1])}
    result["stages_ms"] = stage_times(task, detectors, observations)
    result["pipelined_max_rate"] = pipelined(task, detectors, observations, 0.0)
    result["pipelined_30fps"] = pipelined(task, detectors, observations, 1 / 30)
    # the thesis pipeline on the same frames
    thesis_task = task.model_copy(deep=True)
    thesis_task.features = {**task.features, "flow": {"method": "tvl1" if tvl1_available() else "farneback"},
                            "registration": {"method": "fourier_mellin"},
                            "body": {"source": "urdf"}}
    from taskmon_plugins.motion.flow_prediction import FlowPredictionDetector
    from taskmon_plugins.motion.punet import ProbabilisticUNet

    eo = FlowPredictionDetector(thesis_task, {"variant": "masked", "preset": "thesis", "M": 10, "threads": 0})
    eo.net = ProbabilisticUNet(eo.network_config).eval()
    thesis_detectors = [*build(thesis_task, trial)[:2], eo]
    short = observations[: min(15, len(observations))]
    result["thesis_stages_ms"] = stage_times(thesis_task, thesis_detectors, short)
    result["thesis_flow"] = "tvl1" if tvl1_available() else "farneback (TV-L1 unavailable: no cv2.optflow)"
    result["load_average"] = list(__import__("os").getloadavg())
    for kind in ("wall", "cpu"):
        ours = result["stages_ms"][kind]["total"]
        result[f"speedup_{kind}"] = round(result["thesis_stages_ms"][kind]["total"] / max(ours, 1e-9), 2)
    producer_cpu = sum(result["stages_ms"]["cpu"].get(k, 0.0) for k in PRODUCER_FEATURES)
    consumer_cpu = result["stages_ms"]["cpu"]["total"] - producer_cpu
    # two dedicated cores, one stage each: the slower stage sets the rate
    result["two_core_fps_from_cpu_time"] = round(1000.0 / max(producer_cpu, consumer_cpu, 1e-9), 1)
    result["verdict_latency_from_cpu_time_ms"] = round(producer_cpu + consumer_cpu, 1)
    print(json.dumps(result, indent=1))
    if args.out:
        args.out.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
