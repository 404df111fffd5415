"""End to end through the CLI: `taskmon fit` trains the causal segmentation detector and the action
predictor, `taskmon monitor` runs both on trials recorded without an action timeline."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from taskmon_plugins.segmentation.predictor import SegmentationActionPredictor
from taskmon_plugins.segmentation.synthetic import handover_task, synthetic_handover_dataset

from taskmon.cli import main
from taskmon.report.model import Segment
from taskmon.trial.native import write_trial

TINY = {"stages": 2, "layers": 6, "channels": 16, "epochs": 15, "lr": 2e-3, "batch_size": 2,
        "modalities": ["flow", "wrench", "gripper"], "flow_size": [64, 48]}
FAST_PREDICTOR = {"stages": 1, "layers": 8, "channels": 32, "epochs": 30, "lr": 2e-3,
                  "modalities": ["flow", "wrench", "gripper"], "flow_size": [64, 48]}


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def test_fit_and_monitor_without_a_recorded_timeline(tmp_path, monkeypatch):
    task = handover_task()
    data = task.model_dump(mode="json", exclude_none=True)
    data["detectors"] = [{"type": "segmentation", "config": {**TINY, "causal": True}}]
    task_file = tmp_path / "handover.yaml"
    task_file.write_text(yaml.safe_dump(data, sort_keys=False))
    train_dir, test_dir = tmp_path / "train", tmp_path / "test"
    for trial in synthetic_handover_dataset(12, seed=21):
        write_trial(trial, train_dir / trial.name, frames=np.stack(list(trial.frames)))
    truth = {}
    for trial in synthetic_handover_dataset(2, seed=22):
        folder = write_trial(trial, test_dir / trial.name, frames=np.stack(list(trial.frames)))
        (folder / "robot_actions.npy").unlink()  # recorded without a timeline
        truth[trial.name] = trial.actions
    # the CLI trains the predictor with its default configuration: make that small for the test
    monkeypatch.setattr(SegmentationActionPredictor, "default_config",
                        classmethod(lambda cls: {**SegmentationActionPredictor.__base__.default_config(),
                                                 **_defaults(), **FAST_PREDICTOR}))
    models = tmp_path / "models"
    assert main(["fit", "--task", str(task_file), "--trials", str(train_dir), "--out", str(models),
                 "--action-predictor", "segmentation", "--quiet"]) == 0
    meta = json.loads((models / "models.json").read_text())
    assert meta["action_predictor"]["type"] == "segmentation"
    assert [d["type"] for d in meta["detectors"]] == ["segmentation"]
    out = tmp_path / "reports"
    assert main(["monitor", "--task", str(task_file), "--trial", str(test_dir), "--models", str(models),
                 "--out", str(out), "--no-html", "--no-video"]) == 0
    for name in truth:
        report = json.loads((out / name / "report.json").read_text())
        assert report["actions"] and all(a["predicted"] is not None for a in report["actions"])
        names = [a["name"] for a in report["actions"]]
        assert names[0] == "idle" and "interact" in names
        evidence = [e for e in report["trial_evidence"] if e["detector"] == "segmentation"]
        assert evidence and not evidence[0]["degraded"]
        assert "segmentation" in report["timings"]["detectors_ms"]
        for seg in report.get("predicted_human_actions", []):
            Segment.model_validate(seg)
    # taskmon eval adds the detector's own metrics (outcome accuracy, segmentation scores)
    assert main(["eval", "--task", str(task_file), "--trials", str(test_dir), "--models", str(models),
                 "--out", str(tmp_path / "eval"), "--quiet"]) == 0
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    extra = metrics["segmentation"]["evaluate"]
    assert extra["trials"] == 2 and 0.0 <= extra["outcome_accuracy"] <= 1.0
    assert set(extra["human_actions"]) >= {"frame_accuracy", "f1@10", "f1@25", "f1@50", "edit"}
    assert "robot_actions" not in extra  # the timelines were predicted: nothing recorded to score against


def _defaults() -> dict:
    from taskmon_plugins.segmentation.model import DEFAULTS

    return {**DEFAULTS, "causal": False, "decode": "graph", "switch_penalty": 2.0, "patience": 30, "batch_size": 2}
