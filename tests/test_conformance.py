"""The conformance kit (taskmon.testing) over every installed plugin, and the kit failing broken detectors."""

from __future__ import annotations

import json
import pickle
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest

from taskmon.detectors.contract import Calibration, Detector, FrameContext, Score, Threshold
from taskmon.detectors.discovery import installed_detectors
from taskmon.features.cache import Feature, installed_features
from taskmon.testing import (
    DETECTOR_CHECKS,
    FEATURE_CHECKS,
    PREDICTOR_CHECKS,
    ConformanceError,
    check_action_predictor,
    check_detector,
    check_feature,
)
from taskmon.tracking.predictor import ActionPredictor, installed_action_predictors
from taskmon.trial.trial import WRENCH, Trial

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


@pytest.mark.parametrize("entry", installed_detectors(), ids=lambda e: e.name)
def test_every_installed_detector_keeps_the_contract(entry):
    assert entry.error is None, f"{entry.name} does not load: {entry.error}"
    assert check_detector(entry.plugin_class) == list(DETECTOR_CHECKS)


@pytest.mark.parametrize("entry", installed_features(), ids=lambda e: e.name)
def test_every_installed_feature_keeps_the_contract(entry):
    assert entry.error is None, f"{entry.name} does not load: {entry.error}"
    assert check_feature(entry.plugin_class) == list(FEATURE_CHECKS)


@pytest.mark.parametrize("entry", installed_action_predictors(), ids=lambda e: e.name)
def test_every_installed_action_predictor_keeps_the_contract(entry):
    assert entry.error is None, f"{entry.name} does not load: {entry.error}"
    assert check_action_predictor(entry.plugin_class) == list(PREDICTOR_CHECKS)


# -- the kit fails detectors that break the contract ----------------------------------------------
class MeanForce(Detector):
    """A correct toy: |fz - mean fz of the nominal trials|."""

    name: ClassVar[str] = "mean_force"
    version: ClassVar[str] = "1"
    modalities: ClassVar[tuple[str, ...]] = ("wrench",)
    per_action_thresholds: ClassVar[bool] = False

    def __init__(self, task, config: Mapping[str, Any] | None = None, instance_name: str | None = None) -> None:
        super().__init__(task, config, instance_name)
        self.mean = np.zeros(1)

    def fit(self, trials: Sequence[Trial], progress=None) -> None:
        self.mean = np.array([np.mean(np.concatenate([t.per_frame(WRENCH)[:, 2] for t in trials]))])
        self.fitted = True

    def score_frame(self, context: FrameContext) -> Score | float | None:
        wrench = context.observation.wrench
        return None if wrench is None else Score(float(abs(wrench[2] - self.mean[0])), evidence="fz")

    def state_tensors(self) -> dict[str, np.ndarray]:
        return {"mean": self.mean}

    def load_state_tensors(self, tensors: Mapping[str, np.ndarray]) -> None:
        self.mean = np.asarray(tensors["mean"])


class ReturnsAString(MeanForce):
    def score_frame(self, context):
        return "anomalous"


class ReturnsInfinity(MeanForce):
    def score_frame(self, context):
        return float("inf")


class ForgetsItsMeanOnSave(MeanForce):
    def state_tensors(self):
        return {}

    def load_state_tensors(self, tensors):
        pass


class PicklesItsState(MeanForce):
    def save(self, folder):
        out = super().save(folder)
        (Path(folder) / "state.pkl").write_bytes(pickle.dumps(self.mean))
        return out


class ReadsTheForceBlindly(MeanForce):
    def score_frame(self, context):
        return float(context.observation.wrench[2] - self.mean[0])


class NeverResets(MeanForce):
    """Sums forces over frames and never forgets the previous trial."""

    def __init__(self, task, config=None, instance_name=None):
        super().__init__(task, config, instance_name)
        self.total = 0.0

    def score_frame(self, context):
        self.total += float(context.observation.wrench[2]) if context.observation.wrench is not None else 0.0
        return self.total


class SmellsThings(MeanForce):
    modalities: ClassVar[tuple[str, ...]] = ("wrench", "smell")


class CalibratesToNaN(MeanForce):
    def calibrate(self, nominal_trials, target_fpr=0.01):
        self.calibration = Calibration(default=Threshold(threshold=float("nan"), scale=1.0), target_fpr=target_fpr)
        return self.calibration


class DividesByItsThreshold(MeanForce):
    """Default calibration, but its raw scores read the calibration (raw scores must not: it maps them)."""

    def score_frame(self, context):
        score = super().score_frame(context)
        scale = self.calibration.default.threshold if self.calibration else 1.0
        return None if score is None else score.value / scale


class EndsActionsWithAList(MeanForce):
    def action_ended(self, action, context):
        return [1.0]


def test_a_correct_toy_detector_passes_every_check():
    assert check_detector(MeanForce) == list(DETECTOR_CHECKS)


@pytest.mark.parametrize(("cls", "check", "says"), [
    (SmellsThings, "attributes", "'modalities' must be a tuple of"),
    (ReturnsAString, "score_frame", "score_frame returned str 'anomalous'"),
    (ReturnsInfinity, "score_frame", "is infinite"),
    (EndsActionsWithAList, "score_frame", "action_ended returned list"),
    (CalibratesToNaN, "calibration", "must be finite"),
    (ForgetsItsMeanOnSave, "save_load", "scores trial"),
    (PicklesItsState, "save_load", "state.pkl"),
    (ReadsTheForceBlindly, "missing_modality", "with 'wrench' None on some frames: raised TypeError"),
    (NeverResets, "reset", "reset() must forget per-trial state"),
], ids=lambda v: v.__name__ if isinstance(v, type) else None)
def test_the_kit_names_the_check_a_broken_detector_fails(cls, check, says):
    with pytest.raises(ConformanceError) as caught:
        check_detector(cls)
    assert caught.value.check == check, str(caught.value)
    assert says in str(caught.value)
    assert str(caught.value).startswith(f"detector '{cls.__name__}' fails check '{check}': ")
    assert isinstance(caught.value, AssertionError)  # pytest shows it as a failed assertion


def test_default_calibration_must_put_the_median_at_0_and_the_threshold_at_1():
    with pytest.raises(ConformanceError, match="expected 0") as caught:
        check_detector(DividesByItsThreshold)
    assert caught.value.check == "calibration"


def test_a_config_model_is_checked_when_the_class_declares_one():
    pydantic = pytest.importorskip("pydantic")

    class Strict(pydantic.BaseModel):
        model_config = pydantic.ConfigDict(extra="forbid")
        min_std: float = 0.5

    class Lax(pydantic.BaseModel):
        min_std: float = 0.5

    class StrictForce(MeanForce):
        config_model: ClassVar[type] = Strict

    class LaxForce(MeanForce):
        config_model: ClassVar[type] = Lax

    assert "config" in check_detector(StrictForce)
    with pytest.raises(ConformanceError, match="accepts an unknown key") as caught:
        check_detector(LaxForce)
    assert caught.value.check == "config"


def test_saved_files_are_detector_json_and_safetensors(tmp_path):
    """What the save_load check allows is what Detector.save writes."""
    from taskmon.task.loading import load_task

    detector = MeanForce(load_task("bookshelf_place"))
    detector.save(tmp_path / "d")
    assert sorted(p.name for p in (tmp_path / "d").iterdir()) == ["detector.json", "tensors.safetensors"]
    assert json.loads((tmp_path / "d" / "detector.json").read_text())["type"] == "mean_force"


# -- the kit fails a broken feature and a broken action predictor ---------------------------------
class ForceDelta(Feature):
    """fz minus the previous frame's fz (0 on the first frame)."""

    name: ClassVar[str] = "force_delta"
    stateful: ClassVar[bool] = True

    def __init__(self, task, config=None):
        super().__init__(task, config)
        self.previous: float | None = None

    def reset(self) -> None:
        self.previous = None

    def compute(self, observation, cache):
        if observation.wrench is None:
            return None
        fz = float(observation.wrench[2])
        delta = 0.0 if self.previous is None else fz - self.previous
        self.previous = fz
        return delta


class ForceDeltaWithoutReset(ForceDelta):
    def reset(self) -> None:
        pass


class ForceDeltaBlind(ForceDelta):
    def compute(self, observation, cache):
        return float(observation.joint_positions[0])


def test_the_kit_checks_features():
    assert check_feature(ForceDelta) == list(FEATURE_CHECKS)
    with pytest.raises(ConformanceError, match="reset\\(\\) must forget history") as caught:
        check_feature(ForceDeltaWithoutReset)
    assert caught.value.check == "reset"
    with pytest.raises(ConformanceError, match="with 'joints' None on some frames: raised TypeError") as caught:
        check_feature(ForceDeltaBlind)
    assert caught.value.check == "missing_modality"


class FirstAction(ActionPredictor):
    """Predicts the task's first action everywhere, with the confidence it learned (the share of such frames)."""

    name: ClassVar[str] = "first_action"

    def __init__(self, task, config=None):
        super().__init__(task, config)
        self.confidence = np.zeros(1)

    def fit(self, trials):
        first = self.task.actions[0].id
        self.confidence = np.array([np.mean(np.concatenate([t.actions == first for t in trials]))])

    def predict(self, trial):
        return (np.full(trial.n_frames, self.task.actions[0].id),
                np.full(trial.n_frames, float(self.confidence[0])))

    def state_tensors(self):
        return {"confidence": self.confidence}

    def load_state_tensors(self, tensors):
        self.confidence = np.asarray(tensors["confidence"])


class OverconfidentAction(FirstAction):
    def predict(self, trial):
        actions, confidence = super().predict(trial)
        return actions, confidence + 2.0


class ForgetfulAction(FirstAction):
    def state_tensors(self):
        return {}

    def load_state_tensors(self, tensors):
        pass


def test_the_kit_checks_action_predictors():
    assert check_action_predictor(FirstAction) == list(PREDICTOR_CHECKS)
    with pytest.raises(ConformanceError, match="confidences must be in \\[0, 1\\]") as caught:
        check_action_predictor(OverconfidentAction)
    assert caught.value.check == "predict"
    with pytest.raises(ConformanceError, match="predicts differently") as caught:
        check_action_predictor(ForgetfulAction)
    assert caught.value.check == "save_load"
