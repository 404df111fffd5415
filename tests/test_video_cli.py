"""``taskmon fit`` and ``taskmon monitor`` with the video classifier on written toy trials."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from taskmon_plugins.video.toy import TOY_TASK_YAML, toy_trial

from taskmon.cli import main
from taskmon.trial.native import write_trial

CONFIG = {"n_frames": 8, "size": 24, "width": 4, "epochs": 1, "batch_size": 4, "progress": False, "threads": 1}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("video_cli")
    task = yaml.safe_load(TOY_TASK_YAML)
    task["detectors"] = [{"type": "video_classifier", "name": "video", "config": CONFIG}]
    (root / "task.yaml").write_text(yaml.safe_dump(task, sort_keys=False))
    rng = np.random.default_rng(0)
    split: dict[str, list[str]] = {"train": [], "val": [], "test": []}
    for k, outcome in enumerate([0, 1, 2, 0, 1, 2, 0, 0, 1, 0]):
        name = f"trial_{k:02d}"
        write_trial(toy_trial(outcome, rng, name=name), root / "data" / name)
        split["train" if k < 6 else "val" if k < 8 else "test"].append(name)
    (root / "data" / "split.json").write_text(json.dumps(split))
    return root


def test_fit_then_monitor_gives_clip_verdicts_in_the_report(dataset, tmp_path):
    models = tmp_path / "models"
    assert main(["fit", "--task", str(dataset / "task.yaml"), "--trials", str(dataset / "data"),
                 "--out", str(models), "--quiet"]) == 0
    index = json.loads((models / "models.json").read_text())
    assert [d["type"] for d in index["detectors"]] == ["video_classifier"]
    saved = json.loads((models / index["detectors"][0]["dir"] / "detector.json").read_text())
    assert saved["state"]["trained"] and saved["calibration"]["default"]["threshold"] >= 0.5
    out = tmp_path / "reports"
    code = main(["monitor", "--task", str(dataset / "task.yaml"), "--models", str(models),
                 "--trial", str(dataset / "data" / "trial_08"), "--out", str(out), "--no-html", "--no-video"])
    assert code in (0, 1, 2, 3)  # exit codes may tell the verdict; the report must exist either way
    reports = list(out.rglob("report.json"))
    assert len(reports) == 1
    report = json.loads(reports[0].read_text())
    evidence = [e for e in report["trial_evidence"] if e["detector"] == "video"]
    assert evidence and "video classifier" in evidence[0]["evidence"][0]
    place = [a for a in report["actions"] if a["name"] == "Place"]
    assert place and any(d["detector"] == "video" for d in place[0]["detectors"])
