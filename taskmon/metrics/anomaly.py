"""Anomaly-detection metrics: frame-level ranking quality, trial-level decisions, detection delay.

Implemented with numpy so the definitions are explicit (and cross-checked
against scikit-learn in the tests):

- :func:`auc_roc`: area under the ROC curve, the Mann-Whitney probability
  that a random anomalous frame scores higher than a random nominal one
  (ties count one half);
- :func:`auc_pr`: average precision, the step-wise area under the
  precision-recall curve (sklearn's ``average_precision_score``), which
  does not interpolate optimistically;
- :func:`trial_metrics`: precision, recall, F1 and false-positive rate of
  per-trial failure decisions (a trial fails when any frame alarms);
- :func:`detection_delays`: seconds from the labelled onset of the first
  anomaly to the first alarm at or after it.

Scores are pooled across trials without per-trial normalisation (thesis
section 4.3.4). NaN scores (no opinion) are dropped from ranking metrics.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np


def _clean(labels: np.ndarray, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    labels = np.asarray(labels).astype(bool).reshape(-1)
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    if labels.shape != scores.shape:
        raise ValueError(f"labels ({labels.shape[0]}) and scores ({scores.shape[0]}) differ in length")
    keep = np.isfinite(scores)
    return labels[keep], scores[keep]


def auc_roc(labels: np.ndarray, scores: np.ndarray) -> float:
    """Area under the ROC curve; NaN when only one class is present."""
    y, s = _clean(labels, scores)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    order = np.argsort(s, kind="mergesort")
    ranks = np.empty(len(s), dtype=np.float64)
    sorted_s = s[order]
    # average ranks over ties
    _, first, counts = np.unique(sorted_s, return_index=True, return_counts=True)
    avg = first + (counts - 1) / 2.0 + 1.0
    ranks[order] = np.repeat(avg, counts)
    return float((ranks[y].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))


def roc_curve(labels: np.ndarray, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(false-positive rates, true-positive rates, thresholds), thresholds decreasing, from (0, 0)."""
    y, s = _clean(labels, scores)
    order = np.argsort(-s, kind="mergesort")
    y, s = y[order], s[order]
    distinct = np.r_[np.flatnonzero(np.diff(s)), len(s) - 1] if len(s) else np.array([], dtype=int)
    tps = np.cumsum(y)[distinct]
    fps = (distinct + 1) - tps
    n_pos, n_neg = max(int(y.sum()), 1), max(int((~y).sum()), 1)
    return (np.r_[0.0, fps / n_neg], np.r_[0.0, tps / n_pos], np.r_[np.inf, s[distinct]])


def pr_curve(labels: np.ndarray, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(precision, recall, thresholds), recall increasing from 0 (precision 1 there)."""
    y, s = _clean(labels, scores)
    order = np.argsort(-s, kind="mergesort")
    y, s = y[order], s[order]
    distinct = np.r_[np.flatnonzero(np.diff(s)), len(s) - 1] if len(s) else np.array([], dtype=int)
    tps = np.cumsum(y)[distinct].astype(np.float64)
    predicted = (distinct + 1).astype(np.float64)
    n_pos = max(int(y.sum()), 1)
    return np.r_[1.0, tps / predicted], np.r_[0.0, tps / n_pos], np.r_[np.inf, s[distinct]]


def auc_pr(labels: np.ndarray, scores: np.ndarray) -> float:
    """Average precision: sum over thresholds of (recall gain) x precision; NaN without positives."""
    y, _ = _clean(labels, scores)
    if y.sum() == 0 or len(y) == 0:
        return float("nan")
    precision, recall, _ = pr_curve(labels, scores)
    return float(np.sum(np.diff(recall) * precision[1:]))


@dataclass
class TrialMetrics:
    precision: float
    recall: float
    f1: float
    fpr: float
    true_positives: int
    false_positives: int
    false_negatives: int
    true_negatives: int

    def to_json(self) -> dict[str, float | int]:
        return asdict(self)


def trial_metrics(failed_truth: Sequence[bool], failed_predicted: Sequence[bool]) -> TrialMetrics:
    """Trial-level decisions against the truth (failure = positive)."""
    truth = np.asarray(failed_truth, dtype=bool)
    pred = np.asarray(failed_predicted, dtype=bool)
    tp, fp = int((truth & pred).sum()), int((~truth & pred).sum())
    fn, tn = int((truth & ~pred).sum()), int((~truth & ~pred).sum())
    precision = tp / (tp + fp) if tp + fp else float("nan")
    recall = tp / (tp + fn) if tp + fn else float("nan")
    f1 = 2 * tp / (2 * tp + fp + fn) if (2 * tp + fp + fn) else float("nan")
    fpr = fp / (fp + tn) if fp + tn else float("nan")
    return TrialMetrics(precision, recall, f1, fpr, tp, fp, fn, tn)


def detection_delay(times: np.ndarray, anomalous: np.ndarray, alarms: np.ndarray) -> float | None:
    """Seconds from the first labelled anomalous frame to the first alarm at or after it.

    None when the trial has no labelled anomaly; +inf when the anomaly is never alarmed.
    """
    times = np.asarray(times, dtype=np.float64)
    anomalous = np.asarray(anomalous, dtype=bool)
    alarms = np.asarray(alarms, dtype=bool)
    if not anomalous.any():
        return None
    onset = int(np.argmax(anomalous))
    after = np.flatnonzero(alarms[onset:])
    if len(after) == 0:
        return float("inf")
    return float(times[onset + int(after[0])] - times[onset])


def delay_summary(delays: Sequence[float | None]) -> dict[str, float | int]:
    """Median and mean of the finite delays, and how many anomalies were detected / missed."""
    values = [d for d in delays if d is not None]
    finite = np.array([d for d in values if np.isfinite(d)], dtype=np.float64)
    return {"detection_delay_median_s": float(np.median(finite)) if len(finite) else float("nan"),
            "detection_delay_mean_s": float(np.mean(finite)) if len(finite) else float("nan"),
            "anomalies_detected": int(len(finite)), "anomalies_missed": int(len(values) - len(finite))}


def frame_metrics(labels: np.ndarray, scores: np.ndarray) -> dict[str, float]:
    """Frame-level AUC-ROC and AUC-PR of pooled scores."""
    return {"frame_auc_roc": auc_roc(labels, scores), "frame_auc_pr": auc_pr(labels, scores)}
