"""Failure-classification metrics: per failure mode (multi-label) and per outcome (multi-class).

Thesis chapter 6 reports, per defect type, recall and false-positive rate,
and an F1 score rather than accuracy because nominal trials dominate the
test split; chapter 5 reports accuracy over exclusive outcomes. Both views
come from the same predictions here: a boolean matrix trials x failure
modes (multi-label), and from it one outcome per trial (the highest-
priority asserted mode, or nominal).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


def binary_metrics(true: np.ndarray, pred: np.ndarray) -> dict[str, float | int]:
    """Recall, FPR, precision, F1 of one boolean prediction against one boolean truth.

    Undefined ratios (no positives, no negatives) are NaN; F1 is NaN when
    there is nothing to find, so averages skip classes without support.
    """
    true = np.asarray(true, dtype=bool)
    pred = np.asarray(pred, dtype=bool)
    tp = int(np.sum(true & pred))
    fp = int(np.sum(~true & pred))
    fn = int(np.sum(true & ~pred))
    tn = int(np.sum(~true & ~pred))
    recall = tp / (tp + fn) if tp + fn else float("nan")
    fpr = fp / (fp + tn) if fp + tn else float("nan")
    precision = tp / (tp + fp) if tp + fp else float("nan")
    if tp + fn == 0:
        f1 = float("nan")
    else:
        f1 = 2 * tp / (2 * tp + fp + fn)
    return {"recall": recall, "fpr": fpr, "precision": precision, "f1": f1,
            "tp": tp, "fp": fp, "fn": fn, "tn": tn, "support": tp + fn}


def _auc(true: np.ndarray, scores: np.ndarray) -> float:
    if true.all() or not true.any():
        return float("nan")
    from sklearn.metrics import roc_auc_score

    return float(roc_auc_score(true, scores))


def multilabel_metrics(true: np.ndarray, pred: np.ndarray, names: Sequence[str],
                       scores: np.ndarray | None = None) -> dict[str, Any]:
    """Per failure mode metrics (one-vs-rest) and their macro average over modes with support."""
    true = np.asarray(true, dtype=bool).reshape(len(true), len(names))
    pred = np.asarray(pred, dtype=bool).reshape(len(pred), len(names))
    per_class = {}
    for k, name in enumerate(names):
        entry: dict[str, Any] = binary_metrics(true[:, k], pred[:, k])
        if scores is not None:
            entry["auc_roc"] = _auc(true[:, k], np.asarray(scores)[:, k])
        per_class[name] = entry
    f1s = [m["f1"] for m in per_class.values() if np.isfinite(m["f1"])]
    return {"per_class": per_class, "macro_f1": float(np.mean(f1s)) if f1s else float("nan")}


def outcomes_from_multilabel(matrix: np.ndarray, names: Sequence[str], priority: Sequence[str]) -> list[str]:
    """One outcome per trial: the highest-priority mode set in the row, else "nominal"."""
    order = [names.index(p) for p in priority if p in names]
    order += [k for k in range(len(names)) if k not in order]
    out = []
    for row in np.asarray(matrix, dtype=bool):
        hit = next((k for k in order if row[k]), None)
        out.append("nominal" if hit is None else names[hit])
    return out


def multiclass_metrics(true: Sequence[str], pred: Sequence[str], labels: Sequence[str]) -> dict[str, Any]:
    """Accuracy over exclusive outcomes, per-class recall / F1 and the confusion matrix (rows = truth)."""
    true = list(true)
    pred = list(pred)
    index = {name: k for k, name in enumerate(labels)}
    confusion = np.zeros((len(labels), len(labels)), dtype=np.int64)
    for t, p in zip(true, pred):
        confusion[index[t], index[p]] += 1
    per_class = {name: binary_metrics(np.array([t == name for t in true]), np.array([p == name for p in pred]))
                 for name in labels}
    accuracy = float(np.mean([t == p for t, p in zip(true, pred)])) if true else float("nan")
    return {"accuracy": accuracy, "per_class": per_class, "labels": list(labels), "confusion": confusion.tolist()}


def classification_report(true: np.ndarray, pred: np.ndarray, names: Sequence[str],
                          scores: np.ndarray | None = None, priority: Sequence[str] | None = None) -> dict[str, Any]:
    """Everything ``taskmon eval`` writes for a classifier.

    ``true``/``pred`` are boolean (trials, modes); ``f1`` (the headline,
    as in thesis Table 6.2) is the macro F1 over failure modes with
    support; ``failure`` is the binary failure-vs-nominal view;
    ``outcomes`` the multi-class view with accuracy.
    """
    names = list(names)
    true = np.asarray(true, dtype=bool).reshape(-1, len(names))
    pred = np.asarray(pred, dtype=bool).reshape(-1, len(names))
    multi = multilabel_metrics(true, pred, names, scores)
    priority = list(priority or names)
    outcomes = multiclass_metrics(outcomes_from_multilabel(true, names, priority),
                                  outcomes_from_multilabel(pred, names, priority), ["nominal", *names])
    failure = binary_metrics(true.any(axis=1), pred.any(axis=1))
    return {"trials": int(len(true)), "f1": multi["macro_f1"], "per_class": multi["per_class"],
            "failure": failure, "accuracy": outcomes["accuracy"], "outcomes": outcomes}
