"""Anomaly metrics against scikit-learn and hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.metrics import average_precision_score, roc_auc_score

from taskmon.metrics.anomaly import (
    auc_pr,
    auc_roc,
    delay_summary,
    detection_delay,
    pr_curve,
    roc_curve,
    trial_metrics,
)


def test_auc_matches_sklearn_with_ties_and_nans() -> None:
    rng = np.random.default_rng(0)
    y = rng.random(500) < 0.3
    s = np.round(rng.normal(size=500) + 0.8 * y, 1)  # rounding makes ties
    s_nan = s.copy()
    s_nan[::37] = np.nan
    keep = np.isfinite(s_nan)
    assert auc_roc(y, s) == pytest.approx(roc_auc_score(y, s), abs=1e-12)
    assert auc_pr(y, s) == pytest.approx(average_precision_score(y, s), abs=1e-12)
    assert auc_roc(y, s_nan) == pytest.approx(roc_auc_score(y[keep], s_nan[keep]), abs=1e-12)


def test_perfect_inverted_and_degenerate_rankings() -> None:
    y = np.array([0, 0, 1, 1], bool)
    assert auc_roc(y, np.array([0.1, 0.2, 0.8, 0.9])) == 1.0
    assert auc_roc(y, np.array([0.9, 0.8, 0.2, 0.1])) == 0.0
    assert auc_roc(y, np.ones(4)) == 0.5
    assert auc_pr(y, np.array([0.1, 0.2, 0.8, 0.9])) == 1.0
    assert np.isnan(auc_roc(np.zeros(4, bool), np.arange(4.0)))
    fpr, tpr, _ = roc_curve(y, np.array([0.1, 0.2, 0.8, 0.9]))
    assert fpr[0] == 0 and tpr[-1] == 1 and fpr[-1] == 1
    precision, recall, _ = pr_curve(y, np.array([0.1, 0.2, 0.8, 0.9]))
    assert recall[0] == 0 and recall[-1] == 1 and precision[-1] == 0.5


def test_trial_metrics_and_delays() -> None:
    m = trial_metrics([True, True, False, False, True], [True, False, True, False, True])
    assert (m.true_positives, m.false_positives, m.false_negatives, m.true_negatives) == (2, 1, 1, 1)
    assert m.precision == pytest.approx(2 / 3) and m.recall == pytest.approx(2 / 3)
    assert m.f1 == pytest.approx(2 / 3) and m.fpr == pytest.approx(0.5)
    t = np.arange(10) / 10.0
    anomalous = np.zeros(10, bool)
    anomalous[4:8] = True
    alarms = np.zeros(10, bool)
    alarms[1] = True  # an alarm before the onset does not count as detecting it
    alarms[6] = True
    assert detection_delay(t, anomalous, alarms) == pytest.approx(0.2)
    assert detection_delay(t, anomalous, np.zeros(10, bool)) == float("inf")
    assert detection_delay(t, np.zeros(10, bool), alarms) is None
    summary = delay_summary([0.2, float("inf"), None, 0.4])
    assert summary["detection_delay_median_s"] == pytest.approx(0.3)
    assert summary["anomalies_detected"] == 2 and summary["anomalies_missed"] == 1
