"""Calibration of a task's detectors as a whole: the fused alarm meets the trial-level target.

Each detector calibrates itself (:meth:`taskmon.detectors.contract.Detector.calibrate`,
frame or trial mode). When several detectors are fused, a nominal trial
alarms when *any* of them does, so per-detector trial targets add up. After
every detector is calibrated, :func:`calibrate_fusion` replays the fusion on
the nominal trials the detectors calibrated on (their out-of-fold scores
where they have them) and scales the thresholds of every detector the base
class calibrated by one common factor, so that the fused alarm (with its
persistence window) reaches at most ``target_trial_fpr`` of those trials.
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
    allowed_alarms,
    fpr_upper_bound,
    needed_trials,
    windowed_max,
)
from taskmon.monitor.fusion import FusionConfig, fuse
from taskmon.task.model import TaskModel
from taskmon.trial.trial import Trial

log = logging.getLogger(__name__)

#: How :func:`calibrate_fusion` sets the thresholds of several adjustable detectors: ``tail`` (a log-normal
#: tail per detector and a Gaussian copula between them, so that the union meets the target on new trials)
#: or ``common`` (one common factor on the fused score of the calibration trials).
FUSION_METHODS = ("tail", "common")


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
    segments = [next(iter(row.values())) for row in scores.trials]
    maxima = np.array([windowed_max(s.times, v, s.action_ids, window_s)
                       for s, v, f in zip(segments, scores.fused(detectors, config, [d.instance_name for d in movable]),
                                          fixed_alarmed) if not f])
    level = resolve_trial_level(maxima, target_trial_fpr, window_s, "fused alarm", allowed=max(allowed - fixed, 0), resolved=resolved)
    for d in movable:
        d.calibration = d.calibration.scaled(level.level)  # type: ignore[union-attr]
        d.calibration.fused_level = round(d.calibration.fused_level * level.level, 6)
    summary.update({"level": round(level.level, 6), "trials": n, "allowed_alarms": allowed,
                    "fixed_alarmed": fixed, "alarmed": level.alarmed + fixed, "resolved": resolved,
                    "fpr_upper_95": round(fpr_upper_bound(level.alarmed + fixed, n), 4),
                    "scaled": [d.instance_name for d in movable], "fixed": fixed_names})
    if fixed > allowed:
        summary["warning"] = (f"fused alarm: detectors with fixed thresholds ({', '.join(fixed_names)}) alone "
                              f"flag {fixed} of {n} nominal calibration trials, more than the target "
                              f"{target_trial_fpr:g} allows ({allowed})")
    elif allowed == 0 and len(movable) > 1 and all(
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
    elif not resolved:
        needed = needed_trials(target_trial_fpr) or "more"
        summary["warning"] = (f"fused alarm: a trial false-alarm rate of {target_trial_fpr:g} cannot be resolved "
                              f"with {n} nominal calibration trials ({needed} or more are needed); the "
                              f"thresholds sit above the largest nominal fused maximum")
    if "warning" in summary:
        log.warning(summary["warning"])
    return summary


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
