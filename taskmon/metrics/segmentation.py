"""Metrics of temporal action segmentation and of per-trial outcome prediction.

The segmentation metrics are the ones of the MS-TCN literature (Lea et al.
2017, Farha and Gall 2019) that thesis chapter 5 reports: frame-wise
accuracy, segmental F1 at an IoU overlap (10, 25, 50 percent) and the edit
score. Segment-level scores exist because frame accuracy hides
over-segmentation: a prediction that flickers between two labels can be 90
percent right frame by frame and useless as a timeline.

Every score is a fraction in [0, 1] (multiply by 100 for the thesis'
tables). Scores of many videos are averaged *per video* (the reference code
divided the summed edit score by the number of frames, a defect not to
repeat), except frame accuracy, which is pooled over all frames as in the
literature, and segmental F1, whose TP/FP/FN counts are pooled.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

OVERLAPS = (0.10, 0.25, 0.50)


def segments(labels: Sequence[int] | np.ndarray, ignore: Iterable[int] = ()) -> list[tuple[int, int, int]]:
    """(label, first frame, last frame inclusive) of each run of equal labels, minus ignored labels."""
    labels = np.asarray(labels).reshape(-1)
    if len(labels) == 0:
        return []
    change = np.flatnonzero(np.diff(labels) != 0) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change - 1, [len(labels) - 1]])
    skip = set(int(i) for i in ignore)
    return [(int(labels[s]), int(s), int(e)) for s, e in zip(starts, ends) if int(labels[s]) not in skip]


def frame_accuracy(predicted: np.ndarray, truth: np.ndarray) -> float:
    """Fraction of frames whose predicted label equals the true one (NaN for empty input)."""
    predicted, truth = _pair(predicted, truth)
    return float(np.mean(predicted == truth)) if len(truth) else float("nan")


def levenshtein(a: Sequence[int], b: Sequence[int]) -> int:
    """Edit distance between two label sequences (insert, delete, substitute cost 1)."""
    previous = list(range(len(b) + 1))
    for i, x in enumerate(a, start=1):
        current = [i] + [0] * len(b)
        for j, y in enumerate(b, start=1):
            current[j] = min(previous[j] + 1, current[j - 1] + 1, previous[j - 1] + (x != y))
        previous = current
    return previous[-1]


def edit_score(predicted: np.ndarray, truth: np.ndarray, ignore: Iterable[int] = ()) -> float:
    """1 - normalised edit distance between the segment label sequences of one video."""
    p = [s[0] for s in segments(predicted, ignore)]
    t = [s[0] for s in segments(truth, ignore)]
    longest = max(len(p), len(t))
    if longest == 0:
        return 1.0
    return 1.0 - levenshtein(p, t) / longest


@dataclass(frozen=True)
class SegmentCounts:
    """True positives, false positives, false negatives of segment matching at one overlap."""

    tp: int
    fp: int
    fn: int

    def __add__(self, other: SegmentCounts) -> SegmentCounts:
        return SegmentCounts(self.tp + other.tp, self.fp + other.fp, self.fn + other.fn)

    @property
    def f1(self) -> float:
        if self.tp == 0:
            return 0.0
        precision = self.tp / (self.tp + self.fp)
        recall = self.tp / (self.tp + self.fn)
        return 2 * precision * recall / (precision + recall)


def segment_counts(predicted: np.ndarray, truth: np.ndarray, overlap: float,
                   ignore: Iterable[int] = ()) -> SegmentCounts:
    """Match each predicted segment to the unused true segment of its label with the highest IoU.

    A predicted segment is a true positive when that IoU reaches ``overlap``
    and the true segment was not matched before; otherwise it is a false
    positive. True segments left unmatched are false negatives.
    """
    ignore = tuple(ignore)
    pred = segments(predicted, ignore)
    true = segments(truth, ignore)
    used = [False] * len(true)
    tp = fp = 0
    for label, start, end in pred:
        best, best_iou = -1, 0.0
        for j, (t_label, t_start, t_end) in enumerate(true):
            if t_label != label:
                continue
            inter = min(end, t_end) - max(start, t_start) + 1
            if inter <= 0:
                continue
            union = max(end, t_end) - min(start, t_start) + 1
            iou = inter / union
            if iou > best_iou:
                best, best_iou = j, iou
        if best >= 0 and best_iou >= overlap and not used[best]:
            used[best] = True
            tp += 1
        else:
            fp += 1
    return SegmentCounts(tp, fp, len(true) - sum(used))


def segmental_f1(predicted: np.ndarray, truth: np.ndarray, overlap: float, ignore: Iterable[int] = ()) -> float:
    """F1 of segment matching at an IoU ``overlap`` for one video."""
    return segment_counts(predicted, truth, overlap, ignore).f1


def segmentation_scores(predicted: Sequence[np.ndarray], truth: Sequence[np.ndarray],
                        overlaps: Sequence[float] = OVERLAPS, ignore: Iterable[int] = ()) -> dict[str, float]:
    """Frame accuracy, F1@overlaps and edit score over many videos.

    Keys: ``frame_accuracy``, ``f1@10``, ``f1@25``, ``f1@50`` (for the default
    overlaps), ``edit``, ``videos``. Edit is averaged per video.
    """
    if len(predicted) != len(truth):
        raise ValueError(f"{len(predicted)} predicted sequences but {len(truth)} true ones")
    ignore = tuple(ignore)
    correct = total = 0
    counts = {o: SegmentCounts(0, 0, 0) for o in overlaps}
    edits = []
    for p, t in zip(predicted, truth):
        p, t = _pair(p, t)
        correct += int(np.sum(p == t))
        total += len(t)
        for o in overlaps:
            counts[o] = counts[o] + segment_counts(p, t, o, ignore)
        edits.append(edit_score(p, t, ignore))
    out = {"frame_accuracy": correct / total if total else float("nan")}
    for o in overlaps:
        out[f"f1@{round(o * 100)}"] = counts[o].f1
    out["edit"] = float(np.mean(edits)) if edits else float("nan")
    out["videos"] = len(edits)
    return out


def outcome_accuracy(predicted: Sequence[int], truth: Sequence[int]) -> float:
    """Fraction of trials whose predicted outcome class is right."""
    p, t = np.asarray(predicted).reshape(-1), np.asarray(truth).reshape(-1)
    if len(p) != len(t):
        raise ValueError(f"{len(p)} predicted outcomes but {len(t)} true ones")
    return float(np.mean(p == t)) if len(t) else float("nan")


def accuracy_by_progress(correct: Sequence[np.ndarray], bins: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Accuracy as a function of task progress (thesis Fig. 5.7).

    ``correct[i]`` is a boolean per frame of trial i: was the outcome
    predicted at that frame right. Progress of frame k of an M-frame trial
    is (k + 1) / M. Returns (bin right edges, mean accuracy over trials in
    each bin, each trial weighted equally).
    """
    edges = np.linspace(0.0, 1.0, bins + 1)[1:]
    per_trial = []
    for c in correct:
        c = np.asarray(c, dtype=np.float64).reshape(-1)
        if len(c) == 0:
            continue
        idx = np.clip(np.ceil(edges * len(c)).astype(int) - 1, 0, len(c) - 1)
        per_trial.append(c[idx])
    if not per_trial:
        return edges, np.full(bins, np.nan)
    return edges, np.mean(np.stack(per_trial), axis=0)


def _pair(predicted: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p, t = np.asarray(predicted).reshape(-1), np.asarray(truth).reshape(-1)
    if len(p) != len(t):
        raise ValueError(f"predicted sequence has {len(p)} frames, the true one {len(t)}")
    return p, t
