"""An example third-party detector: how unusual is the force magnitude for the current action?

It learns, from nominal trials, the mean and spread of |f| (the norm of the
force-torque sensor's force) in each action, and scores each frame by its
absolute z-score. Thresholds come from taskmon's default calibration (the
(1 - target FPR) quantile of nominal scores, per action). Learned arrays are
saved as safetensors through ``state_tensors``; nothing is pickled.

Its one setting, ``min_std``, is declared in :class:`ForceZScoreConfig`: the
task YAML's ``config:`` is validated against it (``taskmon validate`` points
at a misspelt key), ``taskmon plugins --config force_zscore`` lists it, and
``taskmon schema`` lets an editor complete it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from taskmon.detectors.config import DetectorConfig
from taskmon.detectors.contract import Detector, FrameContext, ProgressCallback, Score
from taskmon.trial.trial import WRENCH, Trial


class ForceZScoreConfig(DetectorConfig):
    """Settings of ``force_zscore`` (``config:`` of its entry in the task YAML)."""

    min_std: float = Field(default=0.5, gt=0, description=(
        "Floor of the learned spread of |f|, N: a nearly constant force must not make every wobble an alarm."))


class ForceZScoreDetector(Detector):
    name: ClassVar[str] = "force_zscore"
    version: ClassVar[str] = "1"
    modalities: ClassVar[tuple[str, ...]] = ("wrench",)  # needed: without a wrench reading, no opinion
    config_model: ClassVar[type[DetectorConfig]] = ForceZScoreConfig
    config: ForceZScoreConfig

    def __init__(self, task, config: Mapping[str, Any] | None = None, instance_name: str | None = None) -> None:
        super().__init__(task, config, instance_name)
        n = max(a.id for a in task.actions) + 1
        self.mean = np.zeros(n)
        self.std = np.ones(n)

    def fit(self, trials: Sequence[Trial], progress: ProgressCallback | None = None) -> None:
        values: dict[int, list[np.ndarray]] = {}
        for i, trial in enumerate(trials):
            wrench = trial.per_frame(WRENCH)
            if wrench is not None and trial.actions is not None:
                force = np.linalg.norm(wrench[:, :3], axis=1)
                for action in np.unique(trial.actions):
                    values.setdefault(int(action), []).append(force[trial.actions == action])
            if progress:
                progress(i + 1, len(trials))
        for action, chunks in values.items():
            if 0 <= action < len(self.mean):
                data = np.concatenate(chunks)
                data = data[np.isfinite(data)]
                if len(data):
                    self.mean[action] = float(np.mean(data))
                    self.std[action] = max(float(np.std(data)), self.config.min_std)
        self.fitted = True

    def score_frame(self, context: FrameContext) -> Score | None:
        wrench, action = context.observation.wrench, context.action.id
        if wrench is None or action is None or not 0 <= action < len(self.mean):
            return None
        force = float(np.linalg.norm(wrench[:3]))
        if not np.isfinite(force):
            return None
        z = abs(force - self.mean[action]) / self.std[action]
        return Score(value=z, evidence=f"|f| = {force:.1f} N, usually {self.mean[action]:.1f} "
                                       f"± {self.std[action]:.1f} N in action '{context.action.name}'")

    def state_tensors(self) -> dict[str, np.ndarray]:
        return {"mean": self.mean, "std": self.std}

    def load_state_tensors(self, tensors: Mapping[str, np.ndarray]) -> None:
        self.mean = np.asarray(tensors["mean"], dtype=np.float64)
        self.std = np.asarray(tensors["std"], dtype=np.float64)
