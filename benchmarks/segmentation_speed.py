"""Cost of the segmentation plugin: online per-frame network time, feature extraction, training.

Measures, in one process (medians over frames):
- the causal MS-TCN's per-frame cost online (default 2 x 10 x 64, all
  modalities), excluding feature extraction, through the streaming runner;
  baseline: re-running the causal network over the whole history at each
  frame (the naive way), at the same history length;
- per-frame feature extraction at 320x240: small-CNN embedding and DIS flow;
- the detector inside ``monitor_trial`` (what ``taskmon monitor`` runs):
  the monitor's per-frame detector time and the part of it that is network;
- training time of the default configuration on 50 trials.

Run: ``python benchmarks/segmentation_speed.py [--train 50] [--epochs 60]``.
Writes ``docs/segmentation_speed.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import torch
from taskmon_plugins.segmentation.detector import SegmentationDetector
from taskmon_plugins.segmentation.features import FlowEncoder, SmallCNNEncoder
from taskmon_plugins.segmentation.network import MSTCN, NetworkShape
from taskmon_plugins.segmentation.streaming import CausalStream
from taskmon_plugins.segmentation.synthetic import handover_task, synthetic_handover_dataset


def median_ms(samples: list[float]) -> float:
    return float(np.median(samples) * 1000.0)


def network_cost(history: int, dim: int) -> dict[str, float]:
    torch.manual_seed(0)
    net = MSTCN(NetworkShape(video_dim=dim, wrench_dim=6, gripper_dim=1,
                             heads={"outcome": 4, "human": 7, "robot": 5}, causal=True)).eval()
    stream = CausalStream(net)
    rng = np.random.default_rng(0)
    video = rng.normal(size=(history, dim))
    wrench = rng.normal(size=(history, 6))
    grip = rng.normal(size=(history, 1))
    stream.reset()
    steps = []
    for t in range(history):
        t0 = time.perf_counter()
        stream.step(video[t], wrench[t], grip[t])
        steps.append(time.perf_counter() - t0)
    naive = []
    v = torch.from_numpy(video.T[None]).float()
    w = torch.from_numpy(wrench.T[None]).float()
    g = torch.from_numpy(grip.T[None]).float()
    with torch.no_grad():
        for t in (history // 4, history // 2, history - 1):
            for _ in range(5):
                t0 = time.perf_counter()
                net(v[..., :t + 1], w[..., :t + 1], g[..., :t + 1])
                naive.append((t, time.perf_counter() - t0))
    at_end = [s for t, s in naive if t == history - 1]
    return {"history_frames": history, "streaming_ms_per_frame": median_ms(steps),
            "streaming_ms_p95": float(np.percentile(steps, 95) * 1000),
            "naive_recompute_ms_at_end": median_ms(at_end),
            "speedup_at_end": median_ms(at_end) / median_ms(steps)}


def feature_cost(n: int = 60) -> dict[str, float]:
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 255, size=(n, 240, 320, 3), dtype=np.uint8)
    cnn = SmallCNNEncoder()
    flow = FlowEncoder((160, 120))
    cnn_t, flow_t = [], []
    for f in frames:
        t0 = time.perf_counter()
        cnn.encode([f])
        cnn_t.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        flow.step(f)
        flow_t.append(time.perf_counter() - t0)
    return {"frame_size": "320x240", "small_cnn_ms": median_ms(cnn_t[5:]), "dis_flow_160x120_ms": median_ms(flow_t[5:])}


def in_monitor(detector: SegmentationDetector, trial) -> dict[str, float]:
    from taskmon.monitor.offline import monitor_trial

    report = monitor_trial(detector.task, [detector], trial)
    runner = detector._runner
    frames = max(1, runner.frames)
    return {"frames": trial.n_frames, "monitor_detector_ms_per_frame": report.timings.detectors_ms.get(
                detector.instance_name),
            "features_ms_per_frame": 1000 * runner.seconds["features"] / frames,
            "network_ms_per_frame": 1000 * runner.seconds["network"] / frames,
            "human_segments_in_trial_end": len((detector.trial_ended(None) or
                                                 type("S", (), {"details": {}})).details.get("human_actions", []))}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train", type=int, default=50)
    parser.add_argument("--epochs", type=int, default=60)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--data", choices=["simulator", "synthetic"], default="simulator",
                        help="taskmon.simulator handover_r2h at 80x60, 15 fps, or the plugin's 64x48 synthetic ones")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    out: dict = {"machine": {"processor": platform.processor() or platform.machine(), "torch_threads": args.threads,
                             "note": "shared CPU (2 cores, several jobs): medians"}}
    out["network_online"] = network_cost(300, 64 + 48)
    print("network", out["network_online"], flush=True)
    out["features_online"] = feature_cost()
    print("features", out["features_online"], flush=True)
    if args.data == "simulator":
        from taskmon.simulator import simulate_trial, simulated_failures
        from taskmon.task.loading import load_task

        task = load_task("handover_r2h")
        kinds = [None, *simulated_failures(task)]
        rng = np.random.default_rng(7)
        t0 = time.perf_counter()
        trials = [simulate_trial(task, rng, kinds[i % len(kinds)], size=(80, 60), fps=15.0, name=f"s{i}")
                  for i in range(args.train + 1)]
        print(f"simulated {len(trials)} trials in {time.perf_counter() - t0:.0f} s", flush=True)
    else:
        task = handover_task()
        trials = synthetic_handover_dataset(args.train + 1, seed=7)
    detector = SegmentationDetector(task, {"epochs": args.epochs, "flow_size": [160, 120]})
    t0 = time.perf_counter()
    detector.fit(trials[:args.train])
    out["training"] = {"trials": args.train, "frames": int(sum(t.n_frames for t in trials[:args.train])),
                       "seconds": time.perf_counter() - t0, **{k: v for k, v in detector.model.fit_stats.items()
                                                               if k.startswith("seconds") or k == "epochs"},
                       "data": args.data,
                       "config": "2 stages x 10 layers x 64 channels, rgb+flow+wrench+gripper, default config"}
    print("training", out["training"], flush=True)
    out["in_monitor"] = in_monitor(detector, trials[-1])
    print("monitor", out["in_monitor"], flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "segmentation_speed.json").write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
