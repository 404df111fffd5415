"""The pipeline API (taskmon.pipeline): models folder format 2, fit_task, evaluate_task against the CLI."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest
import yaml
from toy_monitoring import WeightDetector, installed, toy_task, toy_trial

from taskmon.cli import main
from taskmon.detectors import discovery
from taskmon.errors import ModelFileError
from taskmon.pipeline.fit import fit_task, select_trials
from taskmon.pipeline.models import MODELS_FORMAT_VERSION, load_models, prepare_models_dir, read_models_json
from taskmon.trial.native import write_trial

ROOT = Path(__file__).resolve().parents[1]


class RecordingWeight(WeightDetector):
    """The toy weight detector, remembering the action durations it had when ``fit`` was called."""

    durations_at_fit: dict[int, float] | None = None

    def fit(self, trials, progress=None):
        self.durations_at_fit = dict(self.expected_durations)
        super().fit(trials, progress=progress)


@pytest.fixture
def toy_data(tmp_path, monkeypatch):
    monkeypatch.setattr(discovery, "installed_detectors", lambda: installed(WeightDetector))
    data = tmp_path / "data"
    split = {"train": [], "val": [], "test": []}
    for i in range(4):
        write_trial(toy_trial(f"train_{i}", seed=i), data / f"train_{i}")
        split["train"].append(f"train_{i}")
    write_trial(toy_trial("train_drop", seed=20, drop_at=40), data / "train_drop")
    split["train"].append("train_drop")
    for i in range(2):
        write_trial(toy_trial(f"val_{i}", seed=10 + i), data / f"val_{i}")
        split["val"].append(f"val_{i}")
    (data / "split.json").write_text(json.dumps(split))
    return data


def test_fit_task_gives_every_detector_the_durations_before_fitting_and_writes_them_top_level(tmp_path, toy_data):
    task = toy_task()
    detector = RecordingWeight(task, instance_name="weight")
    result = fit_task(task, toy_data, tmp_path / "models", detectors=[detector], target_fpr=0.0, progress=False)
    # toy trials: carry (id 2) lasts 30 frames at 10 Hz, i.e. 2.9 s from first to last frame plus one period
    assert result.expected_durations[2] == pytest.approx(3.0)
    assert result.expected_durations[0] == pytest.approx(2.0)
    assert detector.durations_at_fit == result.expected_durations  # set before fit, not after
    meta = json.loads(result.models_path.read_text())
    assert meta["format_version"] == MODELS_FORMAT_VERSION == 2
    assert meta["expected_durations_s"] == {str(k): v for k, v in result.expected_durations.items()}
    assert "expected_durations_s" not in meta["fit"]
    assert meta["fit"] == result.statistics and meta["fit"]["nominal_train_trials"] == 4
    assert meta["fit"]["detectors"]["weight"]["trials"] == 4  # the drop trial is not nominal
    models = load_models(result.folder, task)
    assert models.expected_durations == result.expected_durations
    assert [d.expected_durations for d in models.detectors] == [result.expected_durations]


def test_load_models_puts_the_models_json_durations_on_each_detector(tmp_path, toy_data):
    task = toy_task(detectors=[{"type": "toy_weight", "name": "a"}, {"type": "toy_weight", "name": "b"}])
    result = fit_task(task, toy_data, tmp_path / "m", target_fpr=0.0, progress=False)
    meta = json.loads(result.models_path.read_text())
    meta["expected_durations_s"] = {"0": 1.5, "2": 4.25}  # what load_models gives must come from this field
    result.models_path.write_text(json.dumps(meta))
    models = load_models(tmp_path / "m", task)
    assert [d.instance_name for d in models.detectors] == ["a", "b"]
    assert all(d.expected_durations == {0: 1.5, 2: 4.25} for d in models.detectors)
    assert models.expected_durations == {0: 1.5, 2: 4.25}
    meta["expected_durations_s"] = {"carry": 3.0}
    result.models_path.write_text(json.dumps(meta))
    with pytest.raises(ModelFileError, match=r"'expected_durations_s' key 'carry' must be an action id"):
        load_models(tmp_path / "m", task)


def test_a_version_1_models_folder_asks_to_refit(tmp_path, toy_data):
    task = toy_task()
    result = fit_task(task, toy_data, tmp_path / "old", target_fpr=0.0, progress=False)
    meta = json.loads(result.models_path.read_text())
    durations = meta.pop("expected_durations_s")
    meta["format_version"] = 1
    meta["fit"]["expected_durations_s"] = durations  # where version 1 kept them
    result.models_path.write_text(json.dumps(meta))
    with pytest.raises(ModelFileError, match=r"written by an older taskmon .*refit the models with `taskmon fit"):
        load_models(tmp_path / "old", task)
    with pytest.raises(ModelFileError, match="older taskmon"):
        read_models_json(tmp_path / "old")
    prepare_models_dir(tmp_path / "old")  # refitting into the same folder is allowed, with force
    with pytest.raises(ModelFileError, match="pass --force to replace them whole"):
        fit_task(task, toy_data, tmp_path / "old", target_fpr=0.0, progress=False)
    stale = tmp_path / "old" / "detectors" / "gone"
    stale.mkdir(parents=True)
    again = fit_task(task, toy_data, tmp_path / "old", target_fpr=0.0, progress=False, force=True)
    assert not stale.exists()  # replaced whole: nothing of the earlier fit remains
    assert load_models(again.folder, task).expected_durations == result.expected_durations


def test_cli_fit_and_models_api_agree(tmp_path, toy_data, capsys):
    task_file = tmp_path / "toy.yaml"
    task_file.write_text(yaml.safe_dump(toy_task().model_dump(mode="json", exclude_none=True)))
    assert main(["fit", "--task", str(task_file), "--trials", str(toy_data), "--out", str(tmp_path / "cli"),
                 "--target-fpr", "0", "--quiet"]) == 0
    assert "fitted 1 detector for task toy_carry on 4 nominal trials (2 for calibration)" in capsys.readouterr().out
    api = fit_task(toy_task(), toy_data, tmp_path / "api", target_fpr=0.0, progress=False,
                   data=select_trials(toy_data))
    cli_meta = json.loads((tmp_path / "cli" / "models.json").read_text())
    api_meta = json.loads(api.models_path.read_text())
    assert cli_meta["expected_durations_s"] == api_meta["expected_durations_s"]
    assert cli_meta["fit"]["detectors"]["weight"]["trials"] == api_meta["fit"]["detectors"]["weight"]["trials"]


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    simulator = pytest.importorskip("taskmon.simulator")
    root = tmp_path_factory.mktemp("pipeline_sim")
    simulator.simulate_dataset("bookshelf_place", 6, 1, root / "data", size=(64, 48), workers=1, progress=False)
    return root


def test_fit_task_and_evaluate_task_give_the_metrics_of_the_cli(simulated, capsys):
    import numpy as np

    from taskmon.pipeline.evaluate import evaluate_task
    from taskmon.pipeline.fit import detectors_for
    from taskmon.task import load_task
    from taskmon.trial.layouts import find_trials, load_trial

    data = simulated / "data"
    assert main(["fit", "--task", "bookshelf_place", "--trials", str(data), "--out", str(simulated / "cli_models"),
                 "--detectors", "expectations", "--quiet"]) == 0
    assert main(["eval", "--task", "bookshelf_place", "--trials", str(data), "--models",
                 str(simulated / "cli_models"), "--out", str(simulated / "cli_eval"), "--quiet"]) == 0
    printed = capsys.readouterr().out
    task = load_task("bookshelf_place")
    fitted = fit_task(task, data, simulated / "api_models", detectors=detectors_for(task, ["expectations"])[1],
                      progress=False)
    evaluation = evaluate_task(task, data, fitted.folder, simulated / "api_eval", progress=False)
    cli = json.loads((simulated / "cli_eval" / "metrics.json").read_text())
    api = json.loads(evaluation.metrics_path.read_text())
    assert api == cli
    assert json.loads((simulated / "cli_models" / "models.json").read_text())["expected_durations_s"] == \
        {str(k): v for k, v in fitted.expected_durations.items()}
    test = [load_trial(p) for p in find_trials(data, "test")]
    assert evaluation.split == "test" and evaluation.n_trials == len(test) == 4
    assert api["n_failed_trials"] == sum(t.labels.is_nominal is False for t in test) > 0  # simulator ground truth
    assert api["n_anomalous_frames"] == sum(int(t.labels.frame_mask(t.n_frames).sum()) for t in test)
    assert evaluation.metrics["expectations"]["frame_auc_roc"] == pytest.approx(cli["expectations"]["frame_auc_roc"])
    assert cli["expectations"]["frame_auc_roc"] > 0.6  # the expectations see the simulated failures
    assert f"{cli['expectations']['frame_auc_roc']:6.3f}" in printed
    cli_scores, api_scores = np.load(simulated / "cli_eval" / "scores.npz"), np.load(simulated / "api_eval" / "scores.npz")
    assert sorted(cli_scores.files) == sorted(api_scores.files)
    for key in cli_scores.files:
        np.testing.assert_array_equal(cli_scores[key], api_scores[key])
    assert sorted(p.name for p in (simulated / "api_eval").iterdir()) == ["metrics.json", "pr.svg", "roc.svg",
                                                                         "scores.npz", "trials"]  # no temporaries
    # the per-trial score files the metrics were computed from (issue 17), and nothing else
    assert sorted(p.suffix for p in (simulated / "api_eval" / "trials").iterdir()) == [".json"] + [".scores"] * 4


def test_demo_imports_no_other_cli_module():
    tree = ast.parse((ROOT / "taskmon" / "cli" / "demo.py").read_text(encoding="utf-8"))
    imported = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, "relative import in taskmon/cli/demo.py"
            imported.append(node.module or "")
            imported += [f"{node.module}.{alias.name}" for alias in node.names]
    assert any(name.startswith("taskmon.pipeline") for name in imported)  # it calls the pipeline API
    cli = [name for name in imported if name == "taskmon.cli" or name.startswith("taskmon.cli.")]
    assert cli == [], cli
