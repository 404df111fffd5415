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

#: Old dictionary keys of Score.details and the ScoreDetails field each one fills.
_FIELD_OF_KEY = {"violations": "violations", "expectations": "violations", "expectation": "check",
                 "check": "check", "items": "items", "artifacts": "artifacts", "human_actions": "human_actions"}


@dataclass
class ScoreDetails:
    """What a score says beyond its value, in the fields the core reads; anything else goes in ``extras``.

    - ``violations``: names of the violated expectations or checks (the
      YAML expectation names, ``duration_too_long``, ...). The fusion matches
      them, and ``check``, against the failure modes' ``signatures``.
    - ``check``: the one check that deviates most on this frame, named as a
      signature can name it (``unexpected_motion:book``,
      ``missing_motion:hand``).
    - ``items``: one dict per violation for the report, with at least
      ``expectation`` (its name) and ``sentence`` (what an operator reads);
      the expectations detector adds time, value, bound, unit and margin.
    - ``artifacts``: files the detector wrote for the report (dicts with the
      fields of :class:`taskmon.report.model.Artifact`: kind, path, caption).
    - ``human_actions``: what the person did, as segments (dicts with the
      fields of :class:`taskmon.report.model.Segment`), from a detector that
      predicts it (the segmentation net, at trial end).
    - ``extras``: the detector's own numbers (progress, log-likelihood, ...),
      for its tests, benchmarks and curious readers; the core never reads them.

    For plugins written against the old untyped dict, a ``ScoreDetails`` reads
    and writes like one: ``details["violations"]``, ``details.get("loglik")``,
    ``"frames" in details`` and ``details["action"] = name`` map the known keys
    (``violations``/``expectations``, ``expectation``, ``items``, ``artifacts``,
    ``human_actions``) onto the fields and everything else onto ``extras``; and
    ``Score(details={...})`` accepts a plain dict.
    """

    violations: list[str] = field(default_factory=list)
    check: str | None = None
    items: list[dict[str, Any]] = field(default_factory=list)
    artifacts: list[dict[str, Any]] = field(default_factory=list)
    human_actions: list[dict[str, Any]] = field(default_factory=list)
    extras: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any] | ScoreDetails | None) -> ScoreDetails:
        """Typed details from a plugin's dict (unknown keys go to ``extras``; malformed known ones too)."""
        if isinstance(data, ScoreDetails):
            return data
        details = cls()
        for key, value in (data or {}).items():
            details[str(key)] = value
        return details

    def names(self) -> tuple[str, ...]:
        """Every name a failure-mode signature may match: the violations, then the deviating check."""
        return tuple(dict.fromkeys([*self.violations, *([self.check] if self.check else [])]))

    # -- the old dict's reading and writing ----------------------------------------------------
    def __getitem__(self, key: str) -> Any:
        if key in _FIELD_OF_KEY:
            return getattr(self, _FIELD_OF_KEY[key])
        return self.extras[key]

    def get(self, key: str, default: Any = None) -> Any:
        try:
            value = self[key]
        except KeyError:
            return default
        return default if value is None else value

    def __contains__(self, key: object) -> bool:
        if key in _FIELD_OF_KEY:
            return bool(getattr(self, _FIELD_OF_KEY[str(key)]))
        return key in self.extras

    def __setitem__(self, key: str, value: Any) -> None:
        target = _FIELD_OF_KEY.get(key)
        if target == "check" and (value is None or isinstance(value, str)):
            self.check = value
        elif target == "violations" and isinstance(value, str):
            self.violations = list(dict.fromkeys([*self.violations, value]))
        elif target == "violations" and isinstance(value, (list, tuple)):
            names = []
            for item in value:  # a list of names, or of {"expectation": name, ...} items
                name = item.get("expectation") or item.get("name") if isinstance(item, Mapping) else item
                if isinstance(name, str):
                    names.append(name)
            self.violations = list(dict.fromkeys([*self.violations, *names])) if key == "expectations" \
                else list(dict.fromkeys(names))
        elif target in ("items", "artifacts", "human_actions") and isinstance(value, (list, tuple)):
            setattr(self, target, [dict(v) if isinstance(v, Mapping) else v for v in value])
        else:
            self.extras[key] = value

    def keys(self) -> list[str]:
        known = [k for k in ("violations", "check", "items", "artifacts", "human_actions") if getattr(self, k)]
        return known + list(self.extras)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {k: getattr(self, k) for k in ("violations", "check", "items", "artifacts",
                                                             "human_actions") if getattr(self, k)}
        if self.extras:
            out["extras"] = dict(self.extras)
        return out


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
    details: ScoreDetails = field(default_factory=ScoreDetails)

    def __post_init__(self) -> None:
        self.details = ScoreDetails.from_mapping(self.details)  # a plugin's plain dict becomes typed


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
    details: ScoreDetails = field(default_factory=ScoreDetails)

    def __post_init__(self) -> None:
        self.details = ScoreDetails.from_mapping(self.details)  # a plugin's plain dict becomes typed
