"""Metrics of failure detection, classification and segmentation (one module per kind)."""

from taskmon.metrics.anomaly import (
    TrialMetrics,
    auc_pr,
    auc_roc,
    delay_summary,
    detection_delay,
    frame_metrics,
    pr_curve,
    roc_curve,
    trial_metrics,
)

__all__ = ["TrialMetrics", "auc_pr", "auc_roc", "delay_summary", "detection_delay", "frame_metrics", "pr_curve",
           "roc_curve", "trial_metrics"]
