"""The detector contract with a toy detector, and the models dir: round trips and refusal of foreign files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from toy_monitoring import WeightDetector, installed, toy_task, toy_trial

from taskmon.detectors import discovery
from taskmon.detectors.frames import replay_trial
from taskmon.errors import ModelFileError
from taskmon.pipeline.models import load_models, prepare_models_dir, read_models_json, write_models


@pytest.fixture
def toy_installed(monkeypatch):
    monkeypatch.setattr(discovery, "installed_detectors", lambda: installed(WeightDetector))


def fitted(task):
    detector = WeightDetector(task, instance_name="weight")
    nominal = [toy_trial(f"n{i}", seed=i) for i in range(4)]
    detector.fit(nominal)
    detector.calibrate(nominal, target_fpr=0.01)
    return detector


def scores(detector, trial):
    return np.array([detector.score(context).normalised for context in replay_trial(detector.task, trial)])


def test_contract_fit_score_calibrate_round_trip(tmp_path, toy_installed):
    task = toy_task()
    detector = fitted(task)
    assert detector.mean[2] == pytest.approx(-10.0, abs=0.2)  # learned the book's weight while carrying
    drop = toy_trial("drop", seed=9, drop_at=45)
    before = scores(detector, drop)
    assert before[45:60].min() >= 1.0 and before[:40].max() < 1.0  # alarms exactly while the book is gone
    write_models(tmp_path / "models", task, [detector], fit={"seconds": {"weight": 0.1}})
    models = load_models(tmp_path / "models", task)
    again = models.detectors[0]
    assert again.instance_name == "weight" and isinstance(again, WeightDetector)
    assert again.calibration.default.threshold == pytest.approx(detector.calibration.default.threshold)
    np.testing.assert_allclose(scores(again, drop), before)
    assert read_models_json(tmp_path / "models")["detectors"] == [
        {"name": "weight", "type": "toy_weight", "dir": "detectors/weight"}]


def test_foreign_folders_and_files_are_refused(tmp_path, toy_installed):
    task = toy_task()
    with pytest.raises(ModelFileError, match="missing"):
        load_models(tmp_path, task)
    (tmp_path / "models.json").write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(ModelFileError, match="not a taskmon models file"):
        load_models(tmp_path, task)
    (tmp_path / "models.json").write_text("{not json")
    with pytest.raises(ModelFileError, match="not valid JSON"):
        load_models(tmp_path, task)
    with pytest.raises(ModelFileError, match="not valid JSON"):
        prepare_models_dir(tmp_path)  # never overwrite a foreign models.json


def test_models_of_another_task_or_outside_paths_are_refused(tmp_path, toy_installed):
    task = toy_task()
    write_models(tmp_path / "m", task, [fitted(task)])
    with pytest.raises(ModelFileError, match="fitted for task 'toy_carry', not 'other'"):
        load_models(tmp_path / "m", toy_task(task="other"))
    data = json.loads((tmp_path / "m" / "models.json").read_text())
    data["detectors"][0]["dir"] = "../../etc"
    (tmp_path / "m" / "models.json").write_text(json.dumps(data))
    with pytest.raises(ModelFileError, match="inside the models dir"):
        load_models(tmp_path / "m", task)


def test_tampered_detector_files_are_refused(tmp_path, toy_installed):
    task = toy_task()
    write_models(tmp_path / "m", task, [fitted(task)])
    config = tmp_path / "m" / "detectors" / "weight" / "detector.json"
    meta = json.loads(config.read_text())
    meta["format"] = "pickle-please"
    config.write_text(json.dumps(meta))
    with pytest.raises(ModelFileError, match="not a taskmon detector file"):
        load_models(tmp_path / "m", task)
    write_models(tmp_path / "m2", task, [fitted(task)])
    from safetensors.numpy import save_file

    save_file({"mean": np.zeros(4)}, str(tmp_path / "m2" / "detectors" / "weight" / "tensors.safetensors"))
    with pytest.raises(ModelFileError, match="not written by taskmon"):
        load_models(tmp_path / "m2", task)


def test_non_empty_foreign_folder_is_not_used_as_models_dir(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(ModelFileError, match="not empty"):
        prepare_models_dir(tmp_path)
