"""Calibration of a task's detectors as a whole: the fused alarm meets the trial-level target.

Each detector calibrates itself (:meth:`taskmon.detectors.contract.Detector.calibrate`,
frame or trial mode). When several detectors are fused, a nominal trial
alarms when *any* of them does, so per-detector trial targets add up. After
every detector is calibrated, :func:`calibrate_fusion` moves the thresholds
of every detector the base class calibrated (the learned ones) so that the
fused alarm (with its persistence window) meets ``target_trial_fpr``, on
the nominal trials the detectors calibrated on (their out-of-fold scores
where they have them):

- ``common``: one common factor on every learned threshold, the level at
  which at most the target's share of those trials alarm fused. Used with
  one learned detector, and when the target allows :data:`EMPIRICAL_ALARMS`
  or more calibration alarms (the order statistic is then a fair estimate);
  with fewer, the level is at least the tail model of the fused maxima
  (:func:`~taskmon.detectors.contract.resolve_trial_level`).
- ``tail`` (several learned detectors, fewer allowed alarms, e.g. 1 % or 5 %
  with 15-60 trials, where each detector sits just above its own largest
  maximum and the fused alarm is quiet on the calibration trials by
  construction): a log-normal tail per detector's trial maxima, a Gaussian
  copula between them, and each threshold at the predictive quantile that
  makes the union's rate the target on new trials (:func:`_union_tail`).

Detectors with fixed thresholds (rule-based: expectations, the predicate
chain, or their own trial calibration: the HMM, the video classifier) are
not moved; the trials they alarm on use up the target first.

:func:`learn_min_duration` sets ``fusion.min_duration_s: learn`` from how
long fused alarms last on those nominal trials: the window that keeps all
but ``target`` of them quiet, plus one frame.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from taskmon.common import FusionStrategy
from taskmon.detectors.contract import Detector, TrialScores, resolve_trial_level
from taskmon.detectors.score import (
    DEFAULT_TARGET_FPR,
    EMPIRICAL_ALARMS,
    TailFit,
    allowed_alarms,
    fpr_upper_bound,
    lognormal_tail,
    needed_trials,
    tail_level,
    windowed_max,
)
from taskmon.errors import ConfigError
from taskmon.monitor.fusion import FusionConfig, fuse
from taskmon.task.model import TaskModel
from taskmon.trial.trial import Trial

log = logging.getLogger(__name__)

#: How :func:`calibrate_fusion` sets the thresholds of several adjustable detectors: ``tail`` (a log-normal
#: tail per detector and a Gaussian copula between them, so that the union meets the target on new trials)
#: or ``common`` (one common factor on the fused score of the calibration trials).
FUSION_METHODS = ("tail", "common")

# EMPIRICAL_ALARMS (taskmon.detectors.score): calibration alarms the fused target must allow before the ``tail``
# method gives way to the measured common factor (119 trials at 5 %, 599 at 1 %); the same rule as a detector's own.
#: Below this many nominal trials the ``tail`` method's extrapolation is said to rest on few trials (a warning).
MIN_TAIL_TRIALS = 20
#: Draws of the Gaussian copula that solve for the union's level (fixed seed: the fit is reproducible).
COPULA_DRAWS = 100_000


@dataclass
class FusedScores:
    """Each detector's raw frame scores on the nominal trials the fused calibration uses."""

    trials: list[dict[str, TrialScores]] = field(default_factory=list)  # per trial: detector name -> scores

    def fused(self, detectors: Sequence[Detector], config: FusionConfig, names: Sequence[str] | None = None
              ) -> list[np.ndarray]:
        """Per trial, the fused normalised score of every frame (of the detectors ``names``, default all)."""
        chosen = [d for d in detectors if names is None or d.instance_name in names]
        return [_fuse_frames({d.instance_name: row[d.instance_name].normalised(d.calibration,  # type: ignore[arg-type]
                                                                              d.per_action_thresholds)
                              for d in chosen}, config, len(next(iter(row.values())).values))
                for row in self.trials]


def adjustable(detector: Detector) -> bool:
    """The base class set this detector's thresholds from nominal scores (so a common factor may move them)."""
    return bool(detector.calibration_scores) and detector.calibration is not None


def fused_scores(detectors: Sequence[Detector], trials: Sequence[Trial]) -> FusedScores:
    """Every detector's scores on the nominal trials every adjustable detector calibrated on.

    Kept scores (out of fold where the detector folded) are used as they
    are; a detector without them (fixed thresholds) is replayed on those
    trials. ``trials`` are the Trial objects the kept scores may refer to
    (the nominal training and calibration trials); with no adjustable
    detector, all of them.
    """
    by_id = {id(t): t for t in trials}
    movable = [d for d in detectors if adjustable(d)]
    keys = [s.trial_id for s in movable[0].calibration_scores] if movable else list(by_id)
    for d in movable[1:]:
        have = {s.trial_id for s in d.calibration_scores}
        keys = [k for k in keys if k in have]
    out = FusedScores()
    kept = {d.instance_name: {s.trial_id: s for s in d.calibration_scores} for d in movable}
    for key in keys:
        row: dict[str, TrialScores] = {}
        for d in detectors:
            scores = kept.get(d.instance_name, {}).get(key)
            if scores is None:
                if key not in by_id:
                    break
                scores = d.trial_scores(by_id[key])
            row[d.instance_name] = scores
        else:
            lengths = {len(r.values) for r in row.values()}
            if len(lengths) == 1:
                out.trials.append(row)
            else:
                log.debug("trial %s: detectors scored different frame counts %s; left out of the fused "
                          "calibration", next(iter(row.values())).name, sorted(lengths))
    return out


def _fuse_frames(normalised: dict[str, np.ndarray], config: FusionConfig, n: int) -> np.ndarray:
    if not normalised or not n:
        return np.full(n, np.nan)
    if config.strategy == "max":
        stacked = np.vstack(list(normalised.values()))
        finite = np.isfinite(stacked)
        return np.where(finite.any(axis=0), np.max(np.where(finite, stacked, -np.inf), axis=0), np.nan)
    return np.array([fuse({k: float(v[i]) for k, v in normalised.items()}, config) for i in range(n)])


def calibrate_fusion(task: TaskModel, detectors: Sequence[Detector], trials: Sequence[Trial],
                     target_trial_fpr: float, window_s: float, *, method: str = "tail",
                     scores: FusedScores | None = None) -> dict[str, Any]:
    """Scale the adjustable detectors' thresholds so the fused alarm meets ``target_trial_fpr``; the summary.

    Returns what models.json's ``fit.fusion`` records: the level, how many
    trials it rests on, the nominal trials the fixed detectors flag, and a
    warning when the target cannot be resolved or the fixed ones alone miss it.
    """
    summary: dict[str, Any] = {"target_trial_fpr": target_trial_fpr, "window_s": window_s}
    if task.fusion.strategy == FusionStrategy.BINARY_THRESHOLD.value:
        summary["warning"] = ("fusion strategy binary_threshold is not calibrated as a whole (its kinematic "
                              "override is not a common scale); each detector keeps its own threshold")
        log.warning(summary["warning"])
        return summary
    if method not in FUSION_METHODS:
        raise ConfigError(f"fused calibration: method must be one of {', '.join(FUSION_METHODS)}, got {method!r}")
    movable = [d for d in detectors if adjustable(d)]
    fixed_names = [d.instance_name for d in detectors if not adjustable(d)]
    if not movable:
        summary["note"] = "no detector with thresholds set from nominal scores; nothing to scale"
        return summary
    config = FusionConfig.from_task(task, detectors)
    if scores is None:
        scores = fused_scores(detectors, trials)
    n = len(scores.trials)
    fixed_alarmed = [bool(np.any(v >= 1.0)) for v in scores.fused(detectors, config, fixed_names)] \
        if fixed_names else [False] * n
    fixed = int(sum(fixed_alarmed))
    allowed, resolved = allowed_alarms(target_trial_fpr, n)
    if method == "tail" and len(movable) > 1 and max(allowed - fixed, 0) < EMPIRICAL_ALARMS and n:
        summary.update(_union_tail(detectors, movable, fixed_names, scores, config, fixed_alarmed,
                                   target_trial_fpr, window_s))
        if "warning" in summary:
            log.warning(summary["warning"])
        return summary
    summary["method"] = "common"
    segments = [next(iter(row.values())) for row in scores.trials]
    maxima = np.array([windowed_max(s.times, v, s.action_ids, window_s)
                       for s, v, f in zip(segments, scores.fused(detectors, config, [d.instance_name for d in movable]),
                                          fixed_alarmed) if not f])
    budget = max(target_trial_fpr - fixed / n, 0.1 * target_trial_fpr) if n else target_trial_fpr
    level = resolve_trial_level(maxima, target_trial_fpr, window_s, "fused alarm", allowed=max(allowed - fixed, 0),
                                resolved=resolved, tail_p=budget)
    for d in movable:
        d.calibration = d.calibration.scaled(level.level)  # type: ignore[union-attr]
        d.calibration.fused_level = round(d.calibration.fused_level * level.level, 6)
    summary.update({"level": round(level.level, 6), "trials": n, "allowed_alarms": allowed,
                    "fixed_alarmed": fixed, "alarmed": level.alarmed + fixed, "resolved": resolved,
                    "fpr_upper_95": round(fpr_upper_bound(level.alarmed + fixed, n), 4),
                    "scaled": [d.instance_name for d in movable], "fixed": fixed_names,
                    "level_method": level.method})
    if level.tail is not None:  # fewer than EMPIRICAL_ALARMS allowed: the fused maxima's tail model was asked too
        summary.update({"order_level": level.order_level, "tail": level.tail, "extrapolated": level.extrapolated})
    if fixed > allowed:
        summary["warning"] = (f"fused alarm: detectors with fixed thresholds ({', '.join(fixed_names)}) alone "
                              f"flag {fixed} of {n} nominal calibration trials, more than the target "
                              f"{target_trial_fpr:g} allows ({allowed})")
    elif allowed == 0 and len(movable) > 1 and level.tail is None and all(
            d.calibration is not None and d.calibration.trial is not None and d.calibration.trial.allowed_alarms == 0
            for d in movable):
        # each threshold sits just above its own largest maximum on these trials, so the fused alarm is quiet on
        # them by construction; on new trials the detectors' false alarms add up (measured: docs/monitor.md)
        more = math.ceil(2.0 / target_trial_fpr - 1.0 - 1e-9) if target_trial_fpr > 0 else None
        summary["warning"] = (f"fused alarm: {len(movable)} detectors ({', '.join(d.instance_name for d in movable)}) "
                              f"each sit just above their largest maximum on the same {n} nominal calibration "
                              f"trials (0 alarms allowed at {target_trial_fpr:g}), so these trials cannot show how "
                              f"their false alarms add up on new trials (up to {len(movable)} times the target); "
                              f"give {more or 'more'} or more nominal calibration trials, or fuse fewer learned "
                              f"detectors")
    elif level.warning and level.tail is not None:
        summary["warning"] = level.warning
    elif not resolved:
        needed = needed_trials(target_trial_fpr) or "more"
        summary["warning"] = (f"fused alarm: a trial false-alarm rate of {target_trial_fpr:g} cannot be resolved "
                              f"with {n} nominal calibration trials ({needed} or more are needed); the "
                              f"thresholds sit above the largest nominal fused maximum")
    if "warning" in summary:
        log.warning(summary["warning"])
    return summary


def _union_tail(detectors: Sequence[Detector], movable: Sequence[Detector], fixed_names: Sequence[str],
                scores: FusedScores, config: FusionConfig, fixed_alarmed: Sequence[bool], target_trial_fpr: float,
                window_s: float) -> dict[str, Any]:
    """The ``tail`` method of :func:`calibrate_fusion`: each adjustable detector's threshold where the union meets
    the target on new trials; what ``fit.fusion`` records.

    1. Each detector's windowed trial maxima on its own scale (:func:`windowed_max`), and two tail models of
       them: a log-normal (:func:`taskmon.detectors.score.lognormal_tail`) and a Gumbel on the maxima
       themselves (:func:`~taskmon.detectors.score.gumbel_level`), the classical law of maxima of light-tailed
       scores, whose log is still right-skewed where a log-normal would understate the tail.
    2. How the detectors' maxima go together: rank correlations between them, each replaced by its one-sided
       95 % lower bound (Fisher z) and floored at 0, as an overstated correlation would put the thresholds
       too low; a Gaussian copula with that matrix.
    3. The budget of the learned detectors is the target less the share of calibration trials the fixed
       detectors alarm on; one normal level ``z`` has ``P(max_j Z_j > z) = budget`` under the copula
       (:data:`COPULA_DRAWS` draws, fixed seed), and each detector's threshold is the higher of its two
       predictive quantiles at the marginal tail probability ``1 - Phi(z)`` (between budget / k, independent detectors,
       and the budget itself, identical ones).
    4. Floors: no detector below its own allowed order statistic of the calibration maxima, and no more
       calibration trials alarming fused than the target allows (a common factor >= 1).
    """
    from scipy.stats import norm, rankdata

    n = len(scores.trials)
    fixed = int(sum(fixed_alarmed))
    allowed, resolved = allowed_alarms(target_trial_fpr, n)
    budget = target_trial_fpr - fixed / n
    out: dict[str, Any] = {
        "method": "tail", "trials": n, "allowed_alarms": allowed, "resolved": resolved, "fixed_alarmed": fixed,
        "tail_model": "per detector the higher of two predictive quantiles of its windowed trial maxima, a "
                      "log-normal (Student t, n - 1 df) and a Gumbel (its location-scale pivot); Gaussian copula "
                      "between detectors (rank correlations, 95 % lower bounds, >= 0)",
        "min_tail_trials": MIN_TAIL_TRIALS, "scaled": [d.instance_name for d in movable], "fixed": list(fixed_names)}
    warnings: list[str] = []
    if budget < 0.1 * target_trial_fpr:
        warnings.append(f"fused alarm: detectors with fixed thresholds ({', '.join(fixed_names)}) alone flag {fixed} "
                        f"of {n} nominal calibration trials, about the whole target {target_trial_fpr:g}; the "
                        f"learned detectors are held to a tenth of it")
        budget = 0.1 * target_trial_fpr
    maxima = {d.instance_name: np.array([windowed_max(row[d.instance_name].times,
                                                      row[d.instance_name].normalised(d.calibration,  # type: ignore[arg-type]
                                                                                      d.per_action_thresholds),
                                                      row[d.instance_name].action_ids, window_s)
                                         for row in scores.trials]) for d in movable}
    fits: dict[str, TailFit] = {}
    for d in movable:
        fit = lognormal_tail(maxima[d.instance_name])
        if fit is not None:
            fits[d.instance_name] = fit
    untailed = [d.instance_name for d in movable if d.instance_name not in fits]
    if untailed:
        out["untailed"] = untailed
        out["note"] = (f"{', '.join(untailed)}: fewer than 3 nominal calibration trials reach a positive level, so no "
                       f"tail is fitted; their own trial-level thresholds stay")
    names = list(fits)
    k = len(names)
    room = max(allowed - fixed, 0)  # calibration trials the learned detectors may still alarm on
    out["learned_budget"] = round(budget, 6)
    if k:
        ranks = []
        for name in names:  # normal scores of the ranks (NaN: no opinion, left out; -inf ties at the bottom)
            v = maxima[name]
            z = np.full(n, np.nan)
            finite = ~np.isnan(v)
            m = int(finite.sum())
            z[finite] = norm.ppf((rankdata(v[finite]) - 0.375) / (m + 0.25))
            ranks.append(z)
        corr = np.eye(k)
        for a in range(k):
            for b in range(a + 1, k):
                both = ~np.isnan(ranks[a]) & ~np.isnan(ranks[b])
                m = int(both.sum())
                r = float(np.corrcoef(ranks[a][both], ranks[b][both])[0, 1]) if m > 3 else 0.0
                r = 0.0 if not math.isfinite(r) else r
                low = math.tanh(math.atanh(min(max(r, -0.999), 0.999)) - 1.6449 / math.sqrt(m - 3)) if m > 3 else 0.0
                corr[a, b] = corr[b, a] = max(low, 0.0)
        values, vectors = np.linalg.eigh(corr)  # the lower bounds need not make a correlation matrix: mend it
        corr = vectors @ np.diag(np.clip(values, 1e-6, None)) @ vectors.T
        corr = corr / np.sqrt(np.outer(np.diag(corr), np.diag(corr)))
        if k == 1 or np.allclose(corr, np.eye(k)):  # independent: Sidak, exactly
            z_level = float(norm.isf(1.0 - (1.0 - budget) ** (1.0 / k)))
        else:
            draws = np.random.default_rng(0).standard_normal((COPULA_DRAWS, k)) @ np.linalg.cholesky(corr).T
            z_level = float(np.quantile(draws.max(axis=1), 1.0 - budget))
        marginal = float(norm.sf(z_level))
        out.update({"copula_z": round(z_level, 4), "marginal_tail_p": round(marginal, 6),
                    "extrapolated": marginal < 1.0 / (n + 1),
                    "correlation": {"detectors": names, "lower_95": np.round(corr, 3).tolist()}})
        per: dict[str, Any] = {}
        for d in movable:
            if d.instance_name not in fits:
                continue
            tail = tail_level(maxima[d.instance_name], marginal, room)
            if tail is None:  # cannot happen: the same maxima were fitted above
                continue
            per[d.instance_name] = tail.to_json()
            d.calibration = d.calibration.scaled(tail.level)  # type: ignore[union-attr]
            d.calibration.fused_level = round(d.calibration.fused_level * tail.level, 6)
            if tail.largest_tail_p < 0.05 / n:
                warnings.append(f"fused alarm: {d.instance_name}'s largest nominal trial maximum lies further out than "
                                f"a log-normal tail fitted to {n} trials puts it (tail probability "
                                f"{tail.largest_tail_p:.2g}); its false alarms on new trials may exceed the model's")
        out["detectors"] = per
    # the floor: on the calibration trials themselves the fused alarm may not exceed what the target allows
    fused = [windowed_max(row[movable[0].instance_name].times, v, row[movable[0].instance_name].action_ids, window_s)
             for row, v, f in zip(scores.trials, scores.fused(detectors, config, [d.instance_name for d in movable]),
                                  fixed_alarmed) if not f]
    ordered = sorted((v for v in fused if not math.isnan(v)), reverse=True)
    floor = 1.0
    if room < len(ordered) and ordered[room] >= 1.0:
        floor = ordered[room] * (1 + 1e-6) + 1e-9
        for d in movable:
            d.calibration = d.calibration.scaled(floor)  # type: ignore[union-attr]
            d.calibration.fused_level = round(d.calibration.fused_level * floor, 6)
    alarmed = int(sum(v >= 1.0 for v in (x / floor for x in ordered))) + fixed
    out.update({"floor_level": round(floor, 6), "alarmed": alarmed,
                "fpr_upper_95": round(fpr_upper_bound(alarmed, n), 4),
                "levels": {d.instance_name: d.calibration.fused_level for d in movable  # type: ignore[union-attr]
                           if d.calibration is not None}})
    if n < MIN_TAIL_TRIALS:
        warnings.append(f"fused alarm: the thresholds of {', '.join(names)} extrapolate a log-normal tail of their trial "
                        f"maxima fitted to {n} nominal calibration trials (fewer than {MIN_TAIL_TRIALS}), so the "
                        f"target {target_trial_fpr:g} rests on the model more than on the trials; give more nominal "
                        f"trials")
    if warnings:
        out["warning"] = "; ".join(warnings)
    return out


def learn_min_duration(task: TaskModel, detectors: Sequence[Detector], trials: Sequence[Trial],
                       target_trial_fpr: float | None) -> dict[str, Any]:
    """``fusion.min_duration_s: learn``: the window that keeps all but the target share of nominal trials quiet.

    The longest fused alarm run of each nominal calibration trial (seconds
    from its first to its last frame at or above 1, within one action, as
    :class:`taskmon.monitor.fusion.Persistence` measures); the window is the
    (1 - target) quantile of those (the largest when the target cannot be
    resolved) plus one frame, and lands on every detector's calibration
    (``Calibration.min_duration_s``, read by ``FusionConfig.from_task``).
    """
    target = DEFAULT_TARGET_FPR if target_trial_fpr is None else float(target_trial_fpr)
    config = FusionConfig.from_task(task, detectors)
    scores = fused_scores(detectors, trials)
    runs: list[float] = []
    frame_s: list[float] = []
    for row, values in zip(scores.trials, scores.fused(detectors, config)):
        first = next(iter(row.values()))
        runs.append(longest_run(first.times, values, first.action_ids))
        if len(first.times) > 1:
            frame_s.append(float(np.median(np.diff(first.times))))
    period = float(np.median(frame_s)) if frame_s else 0.0
    allowed, resolved = allowed_alarms(target, len(runs))
    ordered = sorted(runs, reverse=True)
    base = ordered[min(allowed, len(ordered) - 1)] if ordered else 0.0
    window = round(base + period, 4) if base > 0 else 0.0
    for d in detectors:
        if d.calibration is not None:
            d.calibration.min_duration_s = window
    summary = {"min_duration_s": window, "trials": len(runs),
               "longest_nominal_run_s": round(max(runs, default=0.0), 4), "frame_s": round(period, 4),
               "allowed_alarms": allowed, "resolved": resolved}
    log.info("fusion.min_duration_s learned: %.3f s from %d nominal trials (longest nominal alarm %.3f s)",
             window, len(runs), summary["longest_nominal_run_s"])
    return summary


def longest_run(times: np.ndarray, values: np.ndarray, segments: np.ndarray) -> float:
    """Seconds of the longest run of frames at or above 1 within one segment (NaN frames skipped); 0: none.

    A run of one frame counts as a tiny positive duration, so that it is told from no run at all.
    """
    keep = np.isfinite(values)
    times, values, segments = np.asarray(times)[keep], np.asarray(values)[keep], np.asarray(segments)[keep]
    best = 0.0
    start: float | None = None
    for i in range(len(values)):
        if i and segments[i] != segments[i - 1]:
            start = None
        if values[i] >= 1.0:
            start = float(times[i]) if start is None else start
            best = max(best, float(times[i]) - start + 1e-6)
        else:
            start = None
    return best
