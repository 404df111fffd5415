"""The action predictor on real robot data: BIRL Baxter pick-and-place bags.

Each bag of ``../shared/fixtures/real/birl_baxter_pick_place`` records the
skill tag the robot executed (0 idle, 1 approach, 2 grasp, 5 lift, 3 carry,
4 place, 0 idle). The predictor learns from the timelines of five day-2
trials and labels the other three day-2 trials and the day-1 trial (whose
force sensor carries a +17 N bias) from force-torque, gripper and joint
positions, resampled to 10 Hz; no video in these bags.

Run: ``python benchmarks/segmentation_birl.py``; skips when the fixtures
are absent. Writes ``docs/segmentation_birl.json``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch
from taskmon_plugins.segmentation.predictor import SegmentationActionPredictor

from taskmon.metrics.segmentation import segmentation_scores
from taskmon.task.loading import load_task
from taskmon.tracking.predictor import fill_missing_timeline
from taskmon.trial.bags import import_bag, load_mapping
from taskmon.trial.trial import Trial

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / ".." / "shared" / "fixtures" / "real" / "birl_baxter_pick_place" / "nominal"


def at_rate(trial: Trial, hz: float) -> Trial:
    """The same recording ticked at ``hz``: frame times every 1/hz s, actions of the latest frame."""
    times = np.arange(trial.frame_times[0], trial.frame_times[-1], 1.0 / hz)
    idx = np.searchsorted(trial.frame_times, times, side="right") - 1
    return Trial(name=trial.name, frame_times=times, streams=trial.streams, joint_names=trial.joint_names,
                 actions=None if trial.actions is None else trial.actions[idx], labels=trial.labels,
                 task=trial.task, robot=trial.robot)


def main() -> int:
    if not FIXTURES.exists():
        print(f"skipped: {FIXTURES} is absent")
        return 0
    torch.set_num_threads(1)
    task = load_task("birl_pick_place")
    mapping = load_mapping(ROOT / "tasks" / "bag_mappings" / "birl_baxter.yaml")
    trials = {p.stem: at_rate(import_bag(p, mapping).trial, 10.0) for p in sorted(FIXTURES.glob("*.bag"))}
    train = [trials[f"day2_s0{i}"] for i in range(1, 6)]
    held_out = [trials[n] for n in ("day2_s06", "day2_s07", "day2_s08", "day1_S02")]
    predictor = SegmentationActionPredictor(task, {"modalities": ["wrench", "gripper", "joints"]})
    t0 = time.perf_counter()
    predictor.fit(train)
    fit_s = time.perf_counter() - t0
    out = {"train": [t.name for t in train], "fit_seconds": fit_s, "rate_hz": 10.0, "per_trial": {}}
    preds, truth = [], []
    for trial in held_out:
        recorded = trial.actions
        trial.actions = None
        fill_missing_timeline(trial, predictor)
        preds.append(trial.actions)
        truth.append(recorded)
        out["per_trial"][trial.name] = segmentation_scores([trial.actions], [recorded])
        print(trial.name, out["per_trial"][trial.name], flush=True)
    out["held_out"] = segmentation_scores(preds, truth)
    print(json.dumps(out["held_out"], indent=1))
    (ROOT / "docs" / "segmentation_birl.json").write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
