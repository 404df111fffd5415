"""A bad trial does not stop a batch (issue 13, item 1): monitor, eval and fit skip it, say so, exit 3."""

from __future__ import annotations

import json
import shutil

import pytest
from toy_monitoring import toy_task, toy_trial

from taskmon.cli import main
from taskmon.pipeline.problems import EXIT_TRIALS_FAILED
from taskmon.trial.native import write_trial


@pytest.fixture()
def dataset(tmp_path):
    """A toy dataset (expectations only) whose second test trial has a corrupted timestamp file."""
    task = toy_task(actions=[
        {"id": 0, "name": "reach", "duration": {"max": 4.0}},
        {"id": 1, "name": "grasp", "duration": {"max": 2.0}},
        {"id": 2, "name": "carry", "duration": {"max": 6.0},
         "expectations": [{"name": "weight", "signal": "wrench.fz", "below": -5.0}]},
        {"id": 3, "name": "place", "duration": {"max": 4.0}},
    ], detectors=[{"type": "expectations"}])
    import yaml

    task_file = tmp_path / "task.yaml"
    task_file.write_text(yaml.safe_dump(task.model_dump(mode="json", exclude_none=True), sort_keys=False))
    trials = tmp_path / "trials"
    split = {"train": [], "val": [], "test": []}
    plan = [("train", None), ("train", None), ("test", None), ("test", None), ("test", 45)]
    for i, (part, drop) in enumerate(plan):
        name = f"trial_{i}"
        write_trial(toy_trial(name, seed=i, drop_at=drop), trials / name)
        split[part].append(name)
    (trials / "split.json").write_text(json.dumps(split))
    bad = trials / "trial_3"
    stamps = next(p for p in bad.iterdir() if p.name.endswith("_ts.npy"))
    stamps.write_bytes(b"not a numpy file")
    return task_file, trials, tmp_path


def test_monitor_skips_the_bad_trial_reports_it_and_exits_3(dataset, capsys) -> None:
    task_file, trials, root = dataset
    models, out = root / "models", root / "reports"
    assert main(["fit", "--task", str(task_file), "--trials", str(trials), "--out", str(models)]) == 0
    code = main(["monitor", "--task", str(task_file), "--trial", str(trials), "--split", "test",
                 "--models", str(models), "--out", str(out), "--no-video"])
    captured = capsys.readouterr()
    assert code == EXIT_TRIALS_FAILED
    assert "trial_3" in captured.out and "FAILED (load)" in captured.out
    assert "1 of 3 trials failed and were skipped" in captured.out
    assert "Traceback" not in captured.err and "trial_3" in captured.err  # one warning line naming the trial
    # the other trials were monitored and their reports written; the index lists the failed one
    assert json.loads((out / "trial_2" / "report.json").read_text())["verdict"] == "nominal"
    assert json.loads((out / "trial_4" / "report.json").read_text())["verdict"] == "drop"
    index = (out / "index.html").read_text()
    assert "trial_3" in index and "not monitored" in index and "1 could not be monitored" in index


def test_fail_fast_stops_at_the_bad_trial(dataset, capsys) -> None:
    task_file, trials, root = dataset
    models = root / "models"
    assert main(["fit", "--task", str(task_file), "--trials", str(trials), "--out", str(models)]) == 0
    code = main(["monitor", "--task", str(task_file), "--trial", str(trials), "--split", "test",
                 "--models", str(models), "--out", str(root / "r"), "--no-video", "--fail-fast"])
    assert code == 1 and "trial_3" in capsys.readouterr().err
    assert not (root / "r" / "trial_4").exists()


def test_eval_computes_metrics_on_the_others_and_lists_the_bad_trial(dataset, capsys) -> None:
    task_file, trials, root = dataset
    models, out = root / "models", root / "eval"
    assert main(["fit", "--task", str(task_file), "--trials", str(trials), "--out", str(models)]) == 0
    code = main(["eval", "--task", str(task_file), "--trials", str(trials), "--models", str(models),
                 "--out", str(out), "--quiet"])
    assert code == EXIT_TRIALS_FAILED
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["n_trials"] == 2 and metrics["n_failed_trials"] == 1
    assert [f["trial"].endswith("trial_3") and f["stage"] == "load" for f in metrics["failed_trials"]] == [True]
    assert metrics["fused"]["recall"] == 1.0 and metrics["fused"]["fpr"] == 0.0
    ident = metrics["fused"]["identification"]["symbolic"]
    assert ident["detected_failed_trials"] == 1 and ident["confusion"] == {"drop": {"drop": 1}}


def test_fit_leaves_a_bad_training_trial_out(dataset, capsys) -> None:
    task_file, trials, root = dataset
    shutil.copytree(trials / "trial_3", trials / "trial_1", dirs_exist_ok=True)  # a training trial breaks too
    code = main(["fit", "--task", str(task_file), "--trials", str(trials), "--out", str(root / "m")])
    out = capsys.readouterr().out
    assert code == EXIT_TRIALS_FAILED and "on 1 nominal trials" in out
    assert (root / "m" / "models.json").exists()
