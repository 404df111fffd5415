"""The segmentation plugin on `taskmon.simulator`'s handover scenes (handover_r2h).

Two checks of issue 8 on the simulator's trials (rendered at 80x60, 15 fps
to fit a shared CPU):

1. the action predictor, trained on the timelines of 10 trials, labels the
   robot actions of held-out trials (their timeline removed): frame accuracy,
   F1@10/25/50, edit;
2. learning human-action segmentation as an auxiliary task (O+H) against
   outcome-only training (O): outcome accuracy of MS-TCN-B, offline and
   causal, mean of seeds.

Run: ``python benchmarks/segmentation_simulated.py [--seeds 0 1] [--train 24]``.
Writes ``docs/segmentation_simulated.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from taskmon_plugins.segmentation.detector import evaluate_model
from taskmon_plugins.segmentation.model import SegmentationModel
from taskmon_plugins.segmentation.predictor import SegmentationActionPredictor

from taskmon.metrics.segmentation import segmentation_scores
from taskmon.simulator import simulate_trial, simulated_failures
from taskmon.task.loading import load_task
from taskmon.tracking.predictor import fill_missing_timeline
from taskmon.trial.trial import Trial

TASK = "handover_r2h"


def simulated(n: int, seed: int, size: tuple[int, int], fps: float) -> list[Trial]:
    """n trials, outcomes in turn (nominal, then each failure the simulator makes), seeded."""
    kinds: list[str | None] = [None, *simulated_failures(TASK)]
    rng = np.random.default_rng(seed)
    return [simulate_trial(TASK, rng, kinds[i % len(kinds)], size=size, fps=fps, name=f"sim_{seed}_{i:03d}")
            for i in range(n)]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--train", type=int, default=24)
    parser.add_argument("--test", type=int, default=20)
    parser.add_argument("--epochs", type=int, default=40)
    parser.add_argument("--channels", type=int, default=32)
    parser.add_argument("--size", type=int, nargs=2, default=[80, 60])
    parser.add_argument("--fps", type=float, default=15.0)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs")
    args = parser.parse_args()
    torch.set_num_threads(1)
    task = load_task(TASK)
    out: dict = {"settings": {**vars(args), "out": str(args.out)}, "predictor": [], "auxiliary": {}}
    for seed in args.seeds:
        t0 = time.perf_counter()
        train = simulated(args.train, 1000 + seed, tuple(args.size), args.fps)
        test = simulated(args.test, 2000 + seed, tuple(args.size), args.fps)
        print(f"seed {seed}: simulated {len(train) + len(test)} trials in {time.perf_counter() - t0:.0f} s", flush=True)
        shared: dict = {}
        # 1. the action predictor from 10 timelines
        predictor = SegmentationActionPredictor(task, {"seed": seed, "flow_size": [80, 60]})
        predictor.model._memory = shared
        t0 = time.perf_counter()
        predictor.fit(train[:10])
        fit_s = time.perf_counter() - t0
        preds, truth = [], []
        for trial in test:
            recorded = trial.actions
            trial.actions = None
            fill_missing_timeline(trial, predictor)
            preds.append(trial.actions)
            truth.append(recorded)
            trial.actions, trial.actions_predicted, trial.action_confidence = recorded, False, None
        scores = segmentation_scores(preds, truth)
        out["predictor"].append({"seed": seed, "fit_seconds": fit_s, **scores})
        print(f"seed {seed}: predictor {scores}", flush=True)
        # 2. auxiliary human-action task against outcome only
        for causal in (False, True):
            for loss, heads in (("O", ["outcome"]), ("O+H", ["outcome", "human"])):
                model = SegmentationModel(task, {"heads": heads, "causal": causal, "epochs": args.epochs,
                                                 "channels": args.channels, "batch_size": 2, "seed": seed,
                                                 "flow_size": [80, 60]})
                model._memory = shared
                t0 = time.perf_counter()
                model.fit(train)
                metrics = evaluate_model(model, test)
                key = f"{'causal' if causal else 'offline'} B {loss}"
                out["auxiliary"].setdefault(key, []).append(
                    {"seed": seed, "outcome_accuracy": metrics["outcome_accuracy"],
                     "seconds": time.perf_counter() - t0,
                     "human_f1@25": metrics.get("human_actions", {}).get("f1@25")})
                print(f"seed {seed}: {key}: {metrics['outcome_accuracy']:.3f}", flush=True)
    out["summary"] = {
        "predictor_frame_accuracy": float(np.mean([p["frame_accuracy"] for p in out["predictor"]])),
        **{k: float(np.mean([e["outcome_accuracy"] for e in v])) for k, v in out["auxiliary"].items()}}
    print(json.dumps(out["summary"], indent=1))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "segmentation_simulated.json").write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
