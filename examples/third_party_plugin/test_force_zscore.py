"""Checks that the example plugin satisfies taskmon's detector contract, without installing it.

Run with ``pytest examples/third_party_plugin``: the package is imported
from this folder, and the entry point is read from pyproject.toml.
``taskmon.testing.check_detector`` runs the contract's checks (fit on
simulated trials, score types, calibration, save/load, missing sensors,
reset); the second test checks what this detector is for: a force spike.
"""

from __future__ import annotations

import sys
from importlib import import_module
from pathlib import Path

import numpy as np
import tomllib

from taskmon.detectors.contract import Detector, replay
from taskmon.task.model import TaskModel
from taskmon.testing import DETECTOR_CHECKS, check_detector
from taskmon.trial.trial import WRENCH, Stream, Trial

HERE = Path(__file__).resolve().parent


def entry_point_class() -> type:
    """The class named by the pyproject's entry point, imported from this folder."""
    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))
    meta = tomllib.loads((HERE / "pyproject.toml").read_text())
    (name, target), = meta["project"]["entry-points"]["taskmon.detectors"].items()
    module, _, attribute = target.partition(":")
    cls = getattr(import_module(module), attribute)
    assert cls.name == name, "the entry-point name and the class's name must agree"
    return cls


def toy_task() -> TaskModel:
    return TaskModel.model_validate({
        "schema_version": 1, "task": "toy", "robot": {"name": "toy", "urdf": "bundled:mobile_manipulator"},
        "modalities": ["wrench"],
        "actions": [{"id": 0, "name": "reach"}, {"id": 1, "name": "lift"}],
        "detectors": [{"type": "force_zscore"}],
    })


def toy_trial(seed: int, spike: bool = False) -> Trial:
    rng = np.random.default_rng(seed)
    times = np.arange(100) / 10
    actions = np.repeat([0, 1], 50)
    wrench = np.zeros((100, 6))
    wrench[:, 2] = np.where(actions == 1, 10.0, 1.0) + rng.normal(0, 0.3, 100)
    if spike:
        wrench[70, 2] = 40.0
    return Trial(name=f"toy{seed}", frame_times=times, actions=actions, streams={WRENCH: Stream(times, wrench)})


def test_contract() -> None:
    cls = entry_point_class()
    assert issubclass(cls, Detector) and cls.modalities == ("wrench",)
    assert check_detector(cls) == list(DETECTOR_CHECKS)


def test_a_force_spike_is_the_highest_score_and_alarms() -> None:
    cls = entry_point_class()
    task = toy_task()
    detector = cls(task)
    nominal = [toy_trial(s) for s in range(3)]
    detector.fit(nominal)
    detector.calibrate(nominal, target_fpr=0.01)
    scores = [s.value for _, s in replay(detector, toy_trial(9, spike=True))]
    assert int(np.argmax(scores)) == 70
    assert detector.calibrated(scores[70], 1).alarm


def test_config(tmp_path: Path) -> None:
    """The settings are declared once (ForceZScoreConfig): defaults, checks, and a clear error for a typo."""
    import pytest

    from taskmon.errors import ConfigError

    cls = entry_point_class()
    task = toy_task()
    assert cls(task).config.min_std == 0.5
    assert cls(task, {"min_std": 2.0}).config.min_std == 2.0
    with pytest.raises(ConfigError, match="min_sdt: unknown setting of detector 'force_zscore' .known: min_std"):
        cls(task, {"min_sdt": 2.0})
    with pytest.raises(ConfigError, match="min_std: Input should be greater than 0"):
        cls(task, {"min_std": 0})
    detector = cls(task, {"min_std": 2.0})
    detector.fit([toy_trial(s) for s in range(3)])
    detector.save(tmp_path / "d")
    assert cls.load(tmp_path / "d", task).config.min_std == 2.0
