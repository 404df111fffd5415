"""What a detector says about a frame, and how it is put on the common scale.

A detector returns a raw :class:`Score` (higher is more anomalous, in its
own units); its :class:`Calibration` holds a :class:`Threshold` per action
(and a default) that maps raw values affinely so that the median nominal
score is 0 and the threshold is 1. :class:`DetectorScore` is the calibrated
score the monitor, the fusion and the report see.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

#: False-positive rate on nominal frames that thresholds aim at unless told otherwise.
DEFAULT_TARGET_FPR = 0.01


@dataclass
class Score:
    """A detector's raw opinion on a frame (or an action, or a trial).

    ``value`` is higher when more anomalous, NaN when the detector has no
    opinion. ``evidence`` is one sentence an operator can read ("wrench.fz
    = 1.2 N, expected above 3.0 N"); ``failure_mode`` names the task's
    failure mode the detector believes in, if it can tell.
    """

    value: float
    evidence: str | None = None
    failure_mode: str | None = None
    details: dict[str, Any] = field(default_factory=dict)


@dataclass
class Threshold:
    """Affine map of raw scores to the common scale: 0 at the nominal median, 1 at the threshold."""

    threshold: float
    scale: float = 1.0

    def normalise(self, value: float) -> float:
        if not math.isfinite(value):
            return float("nan")
        return 1.0 + (value - self.threshold) / self.scale

    @classmethod
    def from_nominal(cls, values: np.ndarray, target_fpr: float) -> Threshold:
        """Threshold at the (1 - target_fpr) quantile of nominal scores (the maximum when 0)."""
        values = np.asarray(values, dtype=np.float64)
        values = values[np.isfinite(values)]
        if len(values) == 0:
            return cls(threshold=1.0, scale=1.0)
        q = 1.0 - float(target_fpr)
        threshold = float(np.max(values)) if q >= 1.0 else float(np.quantile(values, q, method="higher"))
        median = float(np.median(values))
        spread = threshold - median
        if not spread > 0:
            spread = max(abs(threshold) * 0.1, float(np.std(values)), 1e-6)
            threshold = threshold + 1e-9  # a constant nominal score must not alarm on itself
        return cls(threshold=threshold, scale=spread)


@dataclass
class Calibration:
    """Thresholds of one detector: a default and optionally one per action id."""

    default: Threshold
    per_action: dict[int, Threshold] = field(default_factory=dict)
    target_fpr: float = DEFAULT_TARGET_FPR

    def for_action(self, action_id: int | None) -> Threshold:
        if action_id is not None and action_id in self.per_action:
            return self.per_action[action_id]
        return self.default

    def to_json(self) -> dict[str, Any]:
        return {"default": asdict(self.default), "target_fpr": self.target_fpr,
                "per_action": {str(k): asdict(v) for k, v in self.per_action.items()}}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Calibration:
        return cls(default=Threshold(**data["default"]), target_fpr=float(data.get("target_fpr", DEFAULT_TARGET_FPR)),
                   per_action={int(k): Threshold(**v) for k, v in data.get("per_action", {}).items()})


@dataclass
class DetectorScore:
    """A calibrated score as the monitor, the fusion and the report see it."""

    detector: str
    value: float
    normalised: float
    threshold: float
    alarm: bool
    evidence: str | None = None
    failure_mode: str | None = None
    details: dict[str, Any] = field(default_factory=dict)
