"""What a detector says about a frame, and how it is put on the common scale.

A detector returns a raw :class:`Score` (higher is more anomalous, in its
own units); its :class:`Calibration` holds a :class:`Threshold` per action
(and a default) that maps raw values affinely so that the median nominal
score is 0 and the threshold is 1. :class:`DetectorScore` is the calibrated
score the monitor, the fusion and the report see.

Two calibration modes (docs/monitor.md): ``frame`` puts the threshold at a
quantile of nominal frame scores; ``trial`` then scales it so that at most
``target_trial_fpr`` of the nominal calibration trials would raise an alarm
anywhere (:func:`trial_level`, on the maximum over each trial of the
windowed score, :func:`windowed_max`). When the target allows fewer than
:data:`EMPIRICAL_ALARMS` calibration alarms, that order statistic is not
trusted alone: the level is at least a tail model's predictive level
(:func:`tail_level`: a log-normal and a Gumbel fitted to the maxima).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

#: False-positive rate on nominal frames that thresholds aim at unless told otherwise.
DEFAULT_TARGET_FPR = 0.01

#: How a threshold is chosen: a quantile of nominal frame scores, or a trial-level false-alarm rate.
CALIBRATION_MODES = ("frame", "trial")

#: Calibration alarms a trial-level target must allow (``floor(target * (n + 1)) - 1``) before the order
#: statistic of the trial maxima alone sets a threshold. With k allowed alarms, the rate at which a new nominal
#: trial exceeds a level just above the (k + 1)-th largest of n maxima is Beta(k + 1, n - k) distributed: mean
#: (k + 1) / (n + 1), relative spread about 1 / sqrt(k + 1), so one fit's rate scatters by 100 % around the target
#: at k = 0 and by 41 % from k = 5 (119 trials at 5 %, 599 at 1 %). Below that, a tail model fitted to the maxima
#: (:func:`tail_level`) also sets a floor, for a single detector's own threshold
#: (:func:`taskmon.detectors.contract.resolve_trial_level`) as for the fused alarm
#: (:func:`taskmon.pipeline.calibration.calibrate_fusion`).
EMPIRICAL_ALARMS = 5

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
    - ``unchecked``: on an end-of-action score, the checks of the action that
      had nothing to read for the whole action (an object expectation whose
      boxes were all missing): no opinion, so the failure identification
      does not count them as checks that held.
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
    unchecked: list[str] = field(default_factory=list)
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


    def scaled(self, level: float) -> Threshold:
        """The threshold that alarms where this one's normalised score reaches ``level`` (> 0).

        The new normalised score is the old one divided by ``level``, so the
        nominal median stays at 0 and a common level for several detectors
        commutes with their fusion (max, mean, k-th largest, weighted mean).
        """
        return Threshold(threshold=self.threshold + (level - 1.0) * self.scale, scale=self.scale * level)


@dataclass
class TrialLevel:
    """How a trial-level threshold was chosen: what it rests on and how sure it is."""

    target_trial_fpr: float
    trials: int  # nominal trials the level rests on (calibration trials plus out-of-fold training trials)
    level: float  # the frame-quantile normalised score the threshold was moved to (1: unchanged)
    allowed_alarms: int  # calibration trials allowed to alarm: floor(target * trials)
    alarmed: int  # calibration trials whose maximum reaches the chosen threshold
    resolved: bool  # target * trials >= 1: the empirical quantile exists
    fpr_upper_95: float  # one-sided 95 % upper bound on the trial false-alarm rate (Clopper-Pearson)
    out_of_fold: int = 0  # of ``trials``, how many were scored out of fold
    window_s: float = 0.0  # the persistence window the maxima were taken over (fusion.min_duration_s)
    warning: str | None = None
    #: ``order``: the order statistic of the trial maxima set the level; ``tail``: the tail model's predictive
    #: level was higher (fewer than EMPIRICAL_ALARMS allowed alarms, :func:`tail_level`).
    method: str = "order"
    order_level: float | None = None  # the order statistic's level (None: the tail model was not asked)
    tail: dict[str, Any] | None = None  # the tail model (TailLevel.to_json plus ``tail_p``), when one was fitted
    extrapolated: bool = False  # the tail probability lies below 1 / (n + 1): beyond what the trials can show

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> TrialLevel:
        return cls(**{k: data[k] for k in cls.__dataclass_fields__ if k in data})


@dataclass
class Calibration:
    """Thresholds of one detector: a default and optionally one per action id.

    ``mode`` is ``frame`` (quantile of nominal frame scores) or ``trial``
    (then ``trial`` says how the level was chosen). ``min_duration_s`` is a
    persistence window learned by ``taskmon fit`` for ``fusion.min_duration_s:
    learn`` (the same on every detector of a fit; None when not learned).
    """

    default: Threshold
    per_action: dict[int, Threshold] = field(default_factory=dict)
    target_fpr: float = DEFAULT_TARGET_FPR
    mode: str = "frame"
    trial: TrialLevel | None = None
    min_duration_s: float | None = None
    #: Factor by which the fused calibration scaled this detector's normalised score (1: not at all).
    fused_level: float = 1.0

    def for_action(self, action_id: int | None) -> Threshold:
        if action_id is not None and action_id in self.per_action:
            return self.per_action[action_id]
        return self.default

    def scaled(self, level: float) -> Calibration:
        """Every threshold moved to where the normalised score reaches ``level`` (:meth:`Threshold.scaled`)."""
        return Calibration(default=self.default.scaled(level), target_fpr=self.target_fpr, mode=self.mode,
                           per_action={a: t.scaled(level) for a, t in self.per_action.items()},
                           trial=self.trial, min_duration_s=self.min_duration_s, fused_level=self.fused_level)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"default": asdict(self.default), "target_fpr": self.target_fpr,
                               "per_action": {str(k): asdict(v) for k, v in self.per_action.items()},
                               "mode": self.mode}
        if self.trial is not None:
            out["trial"] = self.trial.to_json()
        if self.min_duration_s is not None:
            out["min_duration_s"] = self.min_duration_s
        if self.fused_level != 1.0:
            out["fused_level"] = self.fused_level
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Calibration:
        mode = str(data.get("mode", "frame"))
        if mode not in CALIBRATION_MODES:
            raise ValueError(f"unknown calibration mode {mode!r}")
        min_duration = data.get("min_duration_s")
        return cls(default=Threshold(**data["default"]), target_fpr=float(data.get("target_fpr", DEFAULT_TARGET_FPR)),
                   per_action={int(k): Threshold(**v) for k, v in data.get("per_action", {}).items()},
                   mode=mode, trial=TrialLevel.from_json(data["trial"]) if data.get("trial") else None,
                   min_duration_s=None if min_duration is None else float(min_duration),
                   fused_level=float(data.get("fused_level", 1.0)))


def windowed_max(times: np.ndarray, values: np.ndarray, segments: np.ndarray | None = None,
                 window_s: float = 0.0) -> float:
    """The highest level an alarm of ``window_s`` seconds reaches in one trial (NaN: no opinion anywhere).

    The value at a frame is the lowest score since ``window_s`` seconds
    before it (the monitor confirms an alarm once its run has lasted
    ``window_s``, :class:`taskmon.monitor.fusion.Persistence`); runs do not
    cross a change of ``segments`` (the action, as the monitor keeps one
    persistence per action). NaN frames are left out, as they neither
    extend nor break a run. With ``window_s`` 0 it is the trial's maximum.
    """
    times = np.asarray(times, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    keep = np.isfinite(values)
    if not keep.any():
        return float("nan")
    seg = np.zeros(len(values), dtype=np.int64) if segments is None else np.asarray(segments)
    times, values, seg = times[keep], values[keep], seg[keep]
    if window_s <= 0:
        return float(values.max())
    best = float("-inf")
    starts = np.flatnonzero(np.r_[True, seg[1:] != seg[:-1]])
    ends = np.r_[starts[1:], len(values)]
    for a, b in zip(starts, ends):
        t, v = times[a:b], values[a:b]
        # first frame j with t_i - t_j + 1e-9 >= window: runs from j..i all qualify; the run must start at or before
        # the latest such j, so the level frame i confirms is min(v[j_latest..i])
        latest = np.searchsorted(t, t - window_s + 1e-9, side="right") - 1
        for i in np.flatnonzero(latest >= 0):
            best = max(best, float(v[latest[i]:i + 1].min()))
    return best if math.isfinite(best) else float("-inf")


def fpr_upper_bound(alarmed: int, trials: int, confidence: float = 0.95) -> float:
    """One-sided Clopper-Pearson upper bound on a false-alarm rate seen as ``alarmed`` of ``trials``.

    The rate p at which seeing ``alarmed`` or fewer alarms has probability
    1 - confidence (bisection on the binomial distribution function).
    """
    if trials <= 0 or alarmed >= trials:
        return 1.0
    alpha = 1.0 - float(confidence)

    def cdf(p: float) -> float:
        if p <= 0.0:
            return 1.0
        if p >= 1.0:
            return 0.0
        logs = [math.lgamma(trials + 1) - math.lgamma(i + 1) - math.lgamma(trials - i + 1)
                + i * math.log(p) + (trials - i) * math.log1p(-p) for i in range(alarmed + 1)]
        top = max(logs)
        return math.exp(top) * sum(math.exp(v - top) for v in logs)

    low, high = 0.0, 1.0
    for _ in range(80):
        mid = 0.5 * (low + high)
        if cdf(mid) > alpha:
            low = mid
        else:
            high = mid
    return high


def allowed_alarms(target_trial_fpr: float, trials: int) -> tuple[int, bool]:
    """How many of ``trials`` nominal calibration trials may alarm, and whether the target is resolved.

    A threshold just above the (k + 1)-th largest of n nominal trial maxima
    is exceeded by a new nominal trial with probability (k + 1) / (n + 1)
    on average (the maxima are exchangeable), so k is the largest with
    (k + 1) / (n + 1) <= target. The target is resolved when k >= 0, i.e.
    with n >= 1 / target - 1 trials (99 for 1 %); with fewer, even the
    largest maximum is too low a threshold on average.
    """
    k = int(math.floor(float(target_trial_fpr) * (trials + 1) + 1e-9)) - 1
    return max(k, 0), k >= 0


def needed_trials(target_trial_fpr: float) -> int | None:
    """Nominal calibration trials needed to resolve a trial-level target (None: a target of 0 never is)."""
    if target_trial_fpr <= 0:
        return None
    return max(int(math.ceil(1.0 / float(target_trial_fpr) - 1.0 - 1e-9)), 1)


def trial_level(maxima: np.ndarray, target_trial_fpr: float, allowed: int | None = None,
                resolved: bool | None = None) -> tuple[float, int, bool]:
    """The level above which at most ``target_trial_fpr`` of the trials' maxima lie; (level, allowed, resolved).

    With ``allowed`` trials allowed to alarm (:func:`allowed_alarms`), the
    level sits just above the (allowed + 1)-th largest maximum. When the
    target cannot be resolved (``n < 1 / target - 1``), that is just above
    the largest maximum, which a new nominal trial exceeds with probability
    about 1 / (n + 1); the level is then also at least a normal fit to the
    maxima at the target quantile (mean + z sd), so that a tail the few
    trials did not reach is extrapolated rather than ignored. ``allowed``
    overrides the number of trials allowed to alarm (some were used up
    elsewhere); the target then counts as resolved when it is >= 1.
    """
    values = np.asarray(maxima, dtype=np.float64)
    values = values[np.isfinite(values)]
    if len(values) == 0:
        return 1.0, 0, False
    if allowed is None:
        allowed, resolved = allowed_alarms(target_trial_fpr, len(values))
    elif resolved is None:
        resolved = allowed >= 1
    ordered = np.sort(values)[::-1]
    if allowed >= len(ordered):
        return float(ordered[-1]) * (1 - 1e-9) - 1e-12, allowed, resolved
    edge = float(ordered[allowed])
    level = edge + max(abs(edge) * 1e-6, 1e-9)
    if not resolved and len(values) >= 3 and target_trial_fpr > 0:
        from statistics import NormalDist

        z = NormalDist().inv_cdf(1.0 - float(target_trial_fpr))
        level = max(level, float(values.mean() + z * values.std(ddof=1)))
    return level, allowed, resolved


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


@dataclass
class TailFit:
    """A log-normal model of one detector's nominal trial maxima (the right tail is what matters).

    ``mu`` and ``sigma`` are the mean and standard deviation of the log
    maxima; ``censored`` counts the trials whose maximum was at or below 0
    (or quiet for the whole window), which sit below every positive one and
    enter the fit by their rank only (regression on order statistics).
    """

    mu: float
    sigma: float
    trials: int  # maxima it rests on, censored included
    censored: int = 0
    largest: float = float("nan")  # the largest maximum, on the scale the fit was made on
    fitted: int = 0  # maxima the line was fitted to (the largest); 0: all ``trials``

    def level(self, tail_p: float) -> float:
        """The maximum a new nominal trial exceeds with probability ``tail_p``: the predictive quantile.

        With mean and spread estimated from n log maxima, a new log maximum
        minus the mean, over ``sigma * sqrt(1 + 1/n)``, is Student-t with
        n - 1 degrees of freedom when the maxima are log-normal; so this
        level is exceeded with probability ``tail_p`` on average over fits,
        not only for the fitted parameters (which would understate the tail
        with few trials). With the line fitted to the largest m maxima only,
        n is m here (a wider allowance for the noisier estimates).
        """
        from scipy.stats import t as student

        n = max(self.fitted or self.trials, 2)
        q = float(student.ppf(1.0 - float(tail_p), df=n - 1))
        return float(math.exp(self.mu + q * self.sigma * math.sqrt(1.0 + 1.0 / n)))

    def tail_p(self, value: float) -> float:
        """Predictive probability that a new nominal trial's maximum reaches ``value`` (the inverse of level)."""
        from scipy.stats import t as student

        if not value > 0:
            return 1.0
        n = max(self.fitted or self.trials, 2)
        return float(student.sf((math.log(value) - self.mu) / (self.sigma * math.sqrt(1.0 + 1.0 / n)), df=n - 1))

    def to_json(self) -> dict[str, Any]:
        return {"mu": round(self.mu, 6), "sigma": round(self.sigma, 6), "trials": self.trials,
                "censored": self.censored, "fitted": self.fitted or self.trials}


#: Fewest positive trial maxima a log-normal tail is fitted to (fewer: no tail model for that detector).
MIN_TAIL_POSITIVE = 3


#: Share of the largest trial maxima a log-normal tail is fitted to (the rest enter by their rank only).
TAIL_SHARE = 2.0 / 3.0


def lognormal_tail(maxima: np.ndarray, share: float = TAIL_SHARE) -> TailFit | None:
    """Fit :class:`TailFit` to the upper part of nominal trial maxima; None when fewer than 3 are above 0.

    NaN (no opinion) is left out. The right tail is what a threshold needs,
    so only the largest ``share`` of the maxima are fitted and the others
    are left-censored (a trial whose maximum is tiny, at or below 0, or -inf
    for a trial too short for the window, would otherwise widen the spread
    of the logs and with it the upper quantile): a least-squares line of
    those log maxima against the normal scores of their ranks among all
    (Blom plotting positions, regression on order statistics), whose
    intercept and slope are the mean and spread of the log maxima.
    ``share`` 1 with nothing censored is the sample mean and deviation.
    """
    values = np.asarray(maxima, dtype=np.float64)
    values = values[~np.isnan(values)]
    positive = np.sort(values[values > 0])
    n = len(values)
    if len(positive) < MIN_TAIL_POSITIVE:
        return None
    keep = min(len(positive), max(MIN_TAIL_POSITIVE, int(math.ceil(float(share) * n))))
    censored = n - keep
    logs = np.log(positive[len(positive) - keep:])
    if censored == 0:
        mu, sigma = float(logs.mean()), float(logs.std(ddof=1))
    else:
        from statistics import NormalDist

        ranks = np.arange(censored + 1, n + 1, dtype=np.float64)
        scores = np.array([NormalDist().inv_cdf(p) for p in (ranks - 0.375) / (n + 0.25)])
        sigma, mu = (float(v) for v in np.polyfit(scores, logs, 1))
    sigma = max(sigma, 1e-3 * max(abs(mu), 1.0), 1e-6)  # identical maxima: a tiny spread, not none
    return TailFit(mu=mu, sigma=sigma, trials=n, censored=censored, largest=float(positive[-1]), fitted=keep)


@functools.lru_cache(maxsize=64)
def gumbel_pivot(n: int, tail_p: float, draws: int = 100_000, seed: int = 0) -> float:
    """The (1 - tail_p) quantile of (X_new - mean) / sd for n + 1 independent Gumbel draws (mean, sd of the n).

    The Gumbel is a location-scale family, so this pivot's distribution does
    not depend on the parameters: ``mean + sd * gumbel_pivot(n, p)`` of n
    Gumbel maxima is exceeded by a new one with probability p on average over
    fits (the predictive quantile, as Student's t is for the normal).
    Monte Carlo with a fixed seed, in blocks (at most 20 M draws in all).
    """
    n = max(int(n), 2)
    draws = int(min(draws, max(20_000_000 // (n + 1), 20_000)))
    rng = np.random.default_rng(seed)
    pivots = []
    for start in range(0, draws, 10_000):
        sample = rng.gumbel(size=(min(10_000, draws - start), n + 1))
        past = sample[:, :n]
        pivots.append((sample[:, n] - past.mean(axis=1)) / past.std(axis=1, ddof=1))
    return float(np.quantile(np.concatenate(pivots), 1.0 - float(tail_p)))


def gumbel_level(maxima: np.ndarray, tail_p: float) -> float | None:
    """The predictive (1 - tail_p) level of a Gumbel fitted to nominal trial maxima on their own scale.

    A trial quiet for the whole window (-inf) counts at the lowest finite
    maximum; NaN is left out. None with fewer than 3 finite maxima.
    """
    values = np.asarray(maxima, dtype=np.float64)
    values = values[~np.isnan(values)]
    finite = values[np.isfinite(values)]
    if len(finite) < MIN_TAIL_POSITIVE:
        return None
    values = np.where(np.isfinite(values), values, finite.min())
    spread = max(float(values.std(ddof=1)), 1e-6)
    return float(values.mean() + spread * gumbel_pivot(len(values), round(float(tail_p), 12)))


@dataclass
class TailLevel:
    """A tail model's threshold on nominal trial maxima: the higher of two predictive levels, and the floor."""

    level: float  # the threshold (on the maxima's scale): the higher model level, or the order-statistic floor
    fit: TailFit  # the log-normal (its mu, sigma and the trials it rests on)
    lognormal_level: float
    gumbel_level: float | None
    tail_p: float  # the tail probability both levels were read at
    own_floor: bool  # the order statistic of the allowed alarms was higher than both models
    largest_tail_p: float  # the log-normal's predictive probability of the largest maximum (small: heavier tail)

    @property
    def tail(self) -> str:
        return "gumbel" if self.gumbel_level is not None and self.gumbel_level > self.lognormal_level else "log-normal"

    def to_json(self) -> dict[str, Any]:
        return {**self.fit.to_json(), "lognormal_level": round(self.lognormal_level, 6),
                "gumbel_level": None if self.gumbel_level is None else round(self.gumbel_level, 6),
                "tail": self.tail, "level": round(self.level, 6), "own_floor": self.own_floor,
                "largest_tail_p": round(self.largest_tail_p, 6)}


def tail_level(maxima: np.ndarray, tail_p: float, room: int) -> TailLevel | None:
    """The level a new nominal trial's maximum exceeds with probability ``tail_p``, from a tail model of ``maxima``.

    The higher of two predictive quantiles of the trials' (windowed) maxima: a
    log-normal of their upper part (:func:`lognormal_tail`, Student t) and a
    Gumbel of the maxima themselves (:func:`gumbel_level`), the classical law of
    maxima of light-tailed scores, whose log is still right-skewed where the
    log-normal would understate the tail; never below the order statistic that
    lets ``room`` of the trials alarm (the trials show that much). None when
    fewer than 3 maxima are above 0 (no tail is fitted). Used for one
    detector's own trial threshold and, per detector, for the fused alarm.
    """
    values = np.asarray(maxima, dtype=np.float64)
    fit = lognormal_tail(values)
    if fit is None:
        return None
    lognormal = fit.level(tail_p)
    gumbel = gumbel_level(values, tail_p)
    level = max(lognormal, gumbel if gumbel is not None else lognormal)
    own = np.sort(values[np.isfinite(values)])[::-1]
    floored = bool(room < len(own) and level <= own[room])
    if floored:
        level = float(own[room]) * (1 + 1e-6) + 1e-9
    return TailLevel(level=float(level), fit=fit, lognormal_level=float(lognormal), gumbel_level=gumbel,
                     tail_p=float(tail_p), own_floor=floored, largest_tail_p=fit.tail_p(fit.largest))
