"""Identification learned from labelled failures, and confidence calibrated on held-out trials.

The symbolic ranking (:mod:`taskmon.monitor.identification`) reasons over
the task model alone. When the training or validation split has labelled
failure trials, ``taskmon fit`` also learns, from the evidence the monitor
gathered in the failed action of each of them, a small interpretable model:
a multinomial logistic regression over evidence features (which signatures
fired and how much of the alarm they covered, which expectations held, the
symbolic scores, the onset's progress through the action). At run time it
ranks the modes it has examples of among those possible in the action; a
mode without examples keeps the symbolic ranking, and so does an action where
the learned model's best guess is not possible or not at least twice as likely
(to the learned model) as the symbolic pick. It decides close calls only: it
does not name a mode whose symbolic score is below half the symbolic pick's,
nor one that a held check contradicts (the candidate's ``held``) over a
symbolic pick that none contradicts. Fitted on a handful of labelled trials
per mode, it otherwise learns what those few happened to share (the action the
failure showed in, checks that held by chance) and overrides clear evidence.

:class:`ConfidenceCalibration` maps the monitor's raw confidence to the
probability that the verdict is right (Platt scaling on held-out trials,
shrunk towards the raw value when there are few): "0.8" then means that
about 8 of 10 such verdicts were right on the calibration trials.

Both are plain numbers saved as JSON with the models (``identification.json``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from taskmon.monitor.identification import Candidate, CheckEvidence, Held
from taskmon.task.model import FailureMode

IDENTIFICATION_FORMAT = "taskmon-identification"
L2 = 0.5  # weight decay of the logistic regression: a few dozen examples, keep it simple
STEPS = 800
#: the learned identifier overrides the symbolic pick only when it finds another mode this many times likelier
OVERRIDE_ODDS = 2.0
#: ... and only for a mode whose symbolic score is at least this share of the symbolic pick's (a close call)
CLOSE_CALL = 0.5


def evidence_features(fired: Sequence[Any], held: Mapping[str, Held], ranked: Sequence[Candidate],
                      action: str | None) -> dict[str, float]:
    """The evidence of one failed action as named features (the learned identifier's input).

    ``sig:<name>``: the share of the alarm a signature covered (detector names
    count 1 when the detector fired); ``held:<name>``: 1 when an expectation
    was checked and held; ``sym:<mode>``: the symbolic score; ``action:<name>``.
    """
    out: dict[str, float] = {}
    for item in fired:
        out[f"sig:{item.detector}"] = 1.0
        checks: Sequence[CheckEvidence] = getattr(item, "checks", ()) or ()
        most = max((c.frames for c in checks), default=0)
        for check in checks:
            share = check.frames / most if most else 1.0
            out[f"sig:{check.name}"] = max(out.get(f"sig:{check.name}", 0.0), share)
        for name in getattr(item, "expectations", ()):
            out.setdefault(f"sig:{name}", 1.0)
        if getattr(item, "failure_mode", None):
            out[f"hint:{item.failure_mode}"] = 1.0
    for name in held:
        out[f"held:{name}"] = 1.0
    for candidate in ranked:
        out[f"sym:{candidate.mode.name}"] = float(candidate.score)
    if action:
        out[f"action:{action}"] = 1.0
    return out


@dataclass
class LearnedIdentifier:
    """Multinomial logistic regression over :func:`evidence_features`; one row of weights per mode."""

    modes: list[str]
    features: list[str]
    weights: np.ndarray  # (modes, features + 1): the last column is the bias
    examples: dict[str, int] = field(default_factory=dict)  # training failures per mode

    def probabilities(self, features: Mapping[str, float], allowed: Sequence[str]) -> dict[str, float]:
        """P(mode | evidence) over the allowed modes the identifier knows (empty when it knows none)."""
        known = [i for i, m in enumerate(self.modes) if m in set(allowed)]
        if not known:
            return {}
        x = np.array([float(features.get(f, 0.0)) for f in self.features] + [1.0])
        logits = self.weights[known] @ x
        p = np.exp(logits - logits.max())
        p /= p.sum()
        return {self.modes[i]: float(v) for i, v in zip(known, p)}

    def choose(self, features: Mapping[str, float], ranked: Sequence[Candidate]) -> tuple[FailureMode, float] | None:
        """The learned pick among the ranked (allowed) modes, or None to keep the symbolic one.

        The symbolic top stays when it is a mode without training examples
        (the learned model cannot speak for it) or when nothing it knows is
        possible here; a mode with no evidence or contradicted by a check that
        held (score 0) is never picked, so an alarm the task model leaves
        unexplained stays ``unknown_failure``.
        """
        if not ranked:
            return None
        top = ranked[0]
        if top.how == "hint" or (top.score > 0 and top.mode.name not in self.modes):
            return None  # a detector's own verdict, or evidence for a mode the model never saw, stands
        # only modes the task model finds evidence for and no held check contradicts: a few labelled examples
        # choose between explanations, they never pin an alarm the task model leaves unexplained on a mode
        ranked = [c for c in ranked if c.score > 0]
        if not ranked:
            return None
        probs = self.probabilities(features, [c.mode.name for c in ranked])
        if not probs:
            return None
        best = max(probs, key=lambda m: probs[m])
        if best != top.mode.name and top.score > 0 and probs[best] < OVERRIDE_ODDS * probs.get(top.mode.name, 0.0):
            best = top.mode.name  # the task model's pick stands unless the learned one is clearly surer
        pick = next(c for c in ranked if c.mode.name == best)
        if best != top.mode.name and top.score > 0 and (
                (pick.held and not top.held) or pick.score < CLOSE_CALL * top.score):
            # a check the learned pick lists was checked and held while none of the symbolic pick's did, or
            # the task model finds far less evidence for it: a few labelled examples decide close calls only
            best = top.mode.name
        mode = next(c.mode for c in ranked if c.mode.name == best)
        return mode, probs[best]

    def to_json(self) -> dict[str, Any]:
        return {"modes": self.modes, "features": self.features, "weights": self.weights.round(6).tolist(),
                "examples": self.examples}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> LearnedIdentifier:
        weights = np.asarray(data["weights"], dtype=float)
        modes, features = [str(m) for m in data["modes"]], [str(f) for f in data["features"]]
        if weights.shape != (len(modes), len(features) + 1) or not np.isfinite(weights).all():
            raise ValueError(f"weights of shape {weights.shape} (finite) do not fit {len(modes)} modes and "
                             f"{len(features)} features")
        return cls(modes, features, weights, {str(k): int(v) for k, v in dict(data.get("examples", {})).items()})


def fit_identifier(samples: Sequence[tuple[Mapping[str, float], str]]) -> LearnedIdentifier | None:
    """Fit on (evidence features, labelled mode) of failed actions; None when fewer than two modes have examples."""
    counts: dict[str, int] = {}
    for _, mode in samples:
        counts[mode] = counts.get(mode, 0) + 1
    modes = sorted(counts)
    if len(modes) < 2:
        return None
    features = sorted({f for feats, _ in samples for f in feats})
    x = np.array([[float(feats.get(f, 0.0)) for f in features] + [1.0] for feats, _ in samples])
    y = np.zeros((len(samples), len(modes)))
    for i, (_, mode) in enumerate(samples):
        y[i, modes.index(mode)] = 1.0
    w = np.zeros((len(modes), x.shape[1]))
    rate = 0.5
    decay = np.full(x.shape[1], L2)
    decay[-1] = 0.0  # the bias is not shrunk
    for _ in range(STEPS):
        logits = x @ w.T
        logits -= logits.max(axis=1, keepdims=True)
        p = np.exp(logits)
        p /= p.sum(axis=1, keepdims=True)
        grad = (p - y).T @ x / len(samples) + w * decay / len(samples)
        w -= rate * grad
    return LearnedIdentifier(modes, features, w, counts)


@dataclass
class ConfidenceCalibration:
    """Platt scaling of the raw confidence: P(right) = sigmoid(a * logit(raw) + b)."""

    a: float = 1.0
    b: float = 0.0
    trials: int = 0  # how many held-out trials it rests on
    right: int = 0

    def __call__(self, raw: float) -> float:
        r = min(max(float(raw), 1e-4), 1 - 1e-4)
        z = self.a * math.log(r / (1 - r)) + self.b
        return float(1.0 / (1.0 + math.exp(-max(min(z, 50.0), -50.0))))

    def to_json(self) -> dict[str, Any]:
        return {"a": round(self.a, 6), "b": round(self.b, 6), "trials": self.trials, "right": self.right}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> ConfidenceCalibration:
        a, b = float(data["a"]), float(data["b"])
        if not (math.isfinite(a) and math.isfinite(b)):
            raise ValueError("calibration parameters must be finite numbers")
        return cls(a, b, int(data.get("trials", 0)), int(data.get("right", 0)))


def fit_confidence(raw: Sequence[float], right: Sequence[bool], prior_weight: float = 2.0) -> ConfidenceCalibration:
    """Platt scaling with a Gaussian prior at the identity (a=1, b=0): with few trials it stays near the raw value."""
    if len(raw) == 0:
        return ConfidenceCalibration()
    r = np.clip(np.asarray(raw, float), 1e-4, 1 - 1e-4)
    z = np.log(r / (1 - r))
    y = np.asarray(right, float)
    # targets smoothed as Platt (1999) suggests: no 0/1 certainty from a handful of trials
    n1, n0 = y.sum(), len(y) - y.sum()
    t = np.where(y > 0, (n1 + 1) / (n1 + 2), 1 / (n0 + 2))
    a, b = 1.0, 0.0
    for _ in range(500):
        p = 1 / (1 + np.exp(-(a * z + b)))
        ga = float(((p - t) * z).sum() + prior_weight * (a - 1.0))
        gb = float((p - t).sum() + prior_weight * b)
        w = p * (1 - p)
        haa = float((w * z * z).sum() + prior_weight)
        hbb = float(w.sum() + prior_weight)
        hab = float((w * z).sum())
        det = haa * hbb - hab * hab
        if det <= 1e-12:
            break
        da, db = (hbb * ga - hab * gb) / det, (haa * gb - hab * ga) / det
        a, b = a - da, b - db
        if abs(da) + abs(db) < 1e-9:
            break
    return ConfidenceCalibration(float(a), float(b), len(y), int(n1))


def expected_calibration_error(confidence: Sequence[float], right: Sequence[bool], bins: int = 10) -> float:
    """Mean |accuracy - confidence| over equal-width confidence bins, weighted by their trials."""
    c, y = np.asarray(confidence, float), np.asarray(right, float)
    if not len(c):
        return float("nan")
    edges = np.linspace(0, 1, bins + 1)
    which = np.clip(np.digitize(c, edges[1:-1]), 0, bins - 1)
    total = 0.0
    for k in range(bins):
        chosen = which == k
        if chosen.any():
            total += chosen.sum() * abs(y[chosen].mean() - c[chosen].mean())
    return float(total / len(c))


@dataclass
class Identification:
    """What fit learned for naming failures and stating confidence (either may be absent)."""

    identifier: LearnedIdentifier | None = None
    confidence: ConfidenceCalibration | None = None

    def to_json(self) -> dict[str, Any]:
        return {"format": IDENTIFICATION_FORMAT, "format_version": 1,
                "identifier": self.identifier.to_json() if self.identifier else None,
                "confidence": self.confidence.to_json() if self.confidence else None}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Identification:
        if data.get("format") != IDENTIFICATION_FORMAT:
            raise ValueError(f"not a {IDENTIFICATION_FORMAT} file (format {data.get('format')!r})")
        ident = data.get("identifier")
        conf = data.get("confidence")
        return cls(LearnedIdentifier.from_json(ident) if ident else None,
                   ConfidenceCalibration.from_json(conf) if conf else None)
