"""`taskmon fit` then `taskmon monitor` end to end on a tiny dataset written to disk."""

from __future__ import annotations

import json

import pytest
import yaml
from toy_monitoring import WeightDetector, installed, toy_task, toy_trial

from taskmon.cli import main
from taskmon.detectors import discovery
from taskmon.report.model import Report
from taskmon.trial.native import write_trial


@pytest.fixture
def dataset(tmp_path, monkeypatch):
    monkeypatch.setattr(discovery, "installed_detectors", lambda: installed(WeightDetector))
    task_file = tmp_path / "toy_carry.yaml"
    task_file.write_text(yaml.safe_dump(toy_task().model_dump(mode="json", exclude_none=True)))
    data = tmp_path / "data"
    split = {"train": [], "val": [], "test": []}
    for i in range(4):
        write_trial(toy_trial(f"train_{i}", seed=i), data / f"train_{i}")
        split["train"].append(f"train_{i}")
    write_trial(toy_trial("train_drop", seed=20, drop_at=40), data / "train_drop")  # not for nominal learners
    split["train"].append("train_drop")
    for i in range(3):
        write_trial(toy_trial(f"val_{i}", seed=10 + i), data / f"val_{i}")
        split["val"].append(f"val_{i}")
    write_trial(toy_trial("test_ok", seed=30), data / "test_ok")
    write_trial(toy_trial("test_drop", seed=31, drop_at=45), data / "test_drop")
    split["test"] = ["test_ok", "test_drop"]
    (data / "split.json").write_text(json.dumps(split))
    return tmp_path, task_file, data


def test_fit_then_monitor_writes_valid_reports(dataset, capsys):
    root, task_file, data = dataset
    models = root / "models"
    assert main(["fit", "--task", str(task_file), "--trials", str(data), "--out", str(models),
                 "--target-fpr", "0", "--quiet"]) == 0
    meta = json.loads((models / "models.json").read_text())
    assert meta["format"] == "taskmon-models" and meta["task"] == "toy_carry"
    assert meta["fit"]["nominal_train_trials"] == 4 and meta["fit"]["calibration_trials"] == 3
    assert meta["fit"]["detectors"]["weight"]["trials"] == 4  # the drop trial is not nominal
    assert meta["fit"]["seconds"]["weight"] >= 0
    assert meta["expected_durations_s"]["2"] == pytest.approx(3.0)
    assert (models / "detectors" / "weight" / "tensors.safetensors").exists()

    out = root / "reports"
    code = main(["monitor", "--task", str(task_file), "--trial", str(data), "--split", "test",
                 "--models", str(models), "--out", str(out)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "test_drop" in printed and "drop" in printed
    ok = Report.model_validate(json.loads((out / "test_ok" / "report.json").read_text()))
    drop = Report.model_validate(json.loads((out / "test_drop" / "report.json").read_text()))
    assert ok.verdict == "nominal" and ok.ground_truth.outcome == 0
    assert drop.verdict == "drop" and drop.failed_action == "carry" and drop.onset == pytest.approx(4.5)
    assert drop.ground_truth.outcome_name == "drop"


def test_monitor_refuses_models_of_another_folder(dataset, capsys):
    root, task_file, data = dataset
    (root / "junk").mkdir()
    code = main(["monitor", "--task", str(task_file), "--trial", str(data / "test_ok"),
                 "--models", str(root / "junk"), "--out", str(root / "o")])
    assert code == 1
    assert "not a models dir written by `taskmon fit`" in capsys.readouterr().err


def test_fit_names_unknown_detectors(dataset, capsys):
    root, task_file, data = dataset
    code = main(["fit", "--task", str(task_file), "--trials", str(data), "--out", str(root / "m"),
                 "--detectors", "nope", "--quiet"])
    assert code == 1
    assert ("'nope' is neither a detector of task 'toy_carry' (configured: weight) nor an installed detector "
            "plugin (installed: toy_weight)") in capsys.readouterr().err


def test_fit_adds_an_installed_detector_the_task_does_not_configure(dataset, capsys):
    root, task_file, data = dataset
    spec = yaml.safe_load(task_file.read_text())
    spec.pop("detectors")
    bare = root / "bare.yaml"
    bare.write_text(yaml.safe_dump(spec))
    models = root / "m"
    assert main(["fit", "--task", str(bare), "--trials", str(data), "--out", str(models), "--detectors", "toy_weight",
                 "--target-fpr", "0", "--quiet"]) == 0
    assert "does not configure 'toy_weight'; fitting it with the plugin's default settings" in capsys.readouterr().err
    meta = json.loads((models / "models.json").read_text())
    assert [d["name"] for d in meta["detectors"]] == ["toy_weight"]
    out = root / "r"
    assert main(["monitor", "--task", str(bare), "--trial", str(data), "--split", "test", "--models", str(models),
                 "--out", str(out), "--no-html"]) == 0
    drop = Report.model_validate(json.loads((out / "test_drop" / "report.json").read_text()))
    ok = Report.model_validate(json.loads((out / "test_ok" / "report.json").read_text()))
    # found in the right action; the failure mode's signature names the instance 'weight', not this one
    assert ok.verdict == "nominal" and drop.verdict == "unknown_failure" and drop.failed_action == "carry"


@pytest.mark.slow
def test_demo_runs_end_to_end_and_finds_what_the_expectations_can_see(tmp_path, capsys):
    pytest.importorskip("taskmon.simulator")
    out = tmp_path / "demo"
    code = main(["demo", "--out", str(out), "--trials", "6", "--seed", "1", "--size", "64x48", "--no-video",
                 "--quiet"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "verdict matches the simulator's ground truth" in printed
    # 6 trials leave 2 nominal ones for training: the motion expectation would only show false alarms
    assert "leaving out motion_expectation: it wants 12 nominal training trials, this demo has 2" in printed
    assert "--trials 40 to include it" in printed
    reports = sorted((out / "reports").glob("*/report.json"))
    assert reports and (out / "reports" / "index.html").exists()
    for path in reports:
        report = Report.model_validate(json.loads(path.read_text()))
        assert (path.parent / "report.html").exists()
        truth = report.ground_truth.outcome_name
        if truth in ("nominal", "book_dropped", "books_disturbed"):  # seen through wrench and gripper
            assert report.verdict == truth, (path, report.summary)


@pytest.mark.real
def test_monitor_gives_a_per_action_report_for_real_birl_bags(real_fixtures, tmp_path):
    bags = sorted((real_fixtures / "birl_baxter_pick_place").glob("*/*.bag"))
    if not bags:
        pytest.skip("no BIRL bags in the real fixtures")
    chosen = [b for b in bags if "anomalous" in b.parts][:1] + [b for b in bags if "nominal" in b.parts][:3]
    trials = tmp_path / "trials"
    for bag in chosen:
        outcome = "1" if "anomalous" in bag.parts else "0"
        assert main(["import-bag", str(bag), "--mapping", "birl_baxter", "--out", str(trials / bag.stem),
                     "--outcome", outcome, "--task", "birl_pick_place"]) == 0
    assert main(["fit", "--task", "birl_pick_place", "--trials", str(trials), "--out", str(tmp_path / "m"),
                 "--quiet"]) == 0
    assert main(["monitor", "--task", "birl_pick_place", "--trial", str(trials), "--models", str(tmp_path / "m"),
                 "--out", str(tmp_path / "r"), "--no-html"]) == 0
    for bag in chosen:
        report = Report.model_validate(json.loads((tmp_path / "r" / bag.stem / "report.json").read_text()))
        names = [a.name for a in report.actions]
        assert {"approach", "grasp", "place"} <= set(names), names
        assert all(a.end >= a.start for a in report.actions)
        assert report.health.frames > 100 and not report.health.degraded
