"""Segmentation metrics on hand-made sequences whose F1 and edit values are worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest

from taskmon.metrics.segmentation import (
    accuracy_by_progress,
    edit_score,
    frame_accuracy,
    levenshtein,
    outcome_accuracy,
    segment_counts,
    segmental_f1,
    segmentation_scores,
    segments,
)

TRUTH = np.array([0, 0, 0, 0, 1, 1, 1, 1, 2, 2])
SHIFTED = np.array([0, 0, 0, 1, 1, 1, 1, 1, 2, 2])  # one boundary one frame early


def test_segments_and_frame_accuracy():
    assert segments(TRUTH) == [(0, 0, 3), (1, 4, 7), (2, 8, 9)]
    assert segments(TRUTH, ignore=[1]) == [(0, 0, 3), (2, 8, 9)]
    assert frame_accuracy(SHIFTED, TRUTH) == pytest.approx(0.9)


def test_shifted_boundary_keeps_segment_scores():
    # IoUs 3/4, 4/5 and 1: every segment matches up to 50 percent overlap, none at 90
    for overlap in (0.10, 0.25, 0.50):
        assert segmental_f1(SHIFTED, TRUTH, overlap) == pytest.approx(1.0)
    counts = segment_counts(SHIFTED, TRUTH, 0.9)
    assert (counts.tp, counts.fp, counts.fn) == (1, 2, 2)
    assert edit_score(SHIFTED, TRUTH) == pytest.approx(1.0)


def test_over_segmentation_is_punished():
    truth = np.zeros(10, dtype=int)
    pred = np.array([0, 0, 0, 1, 0, 0, 0, 0, 0, 0])
    # at 10 %: the first piece (IoU 0.3) takes the true segment, the rest are false positives
    c10 = segment_counts(pred, truth, 0.10)
    assert (c10.tp, c10.fp, c10.fn) == (1, 2, 0)
    assert segmental_f1(pred, truth, 0.10) == pytest.approx(0.5)
    # at 50 %: the first piece is too small, the last one (IoU 0.6) matches
    c50 = segment_counts(pred, truth, 0.50)
    assert (c50.tp, c50.fp, c50.fn) == (1, 2, 0)
    assert edit_score(pred, truth) == pytest.approx(1 - 2 / 3)
    assert frame_accuracy(pred, truth) == pytest.approx(0.9)  # frame accuracy hides it


def test_missed_segment_counts_as_false_negative():
    truth = np.array([0, 0, 1, 1, 2, 2])
    pred = np.array([0, 0, 0, 0, 2, 2])
    c = segment_counts(pred, truth, 0.5)
    assert (c.tp, c.fp, c.fn) == (2, 0, 1)
    assert c.f1 == pytest.approx(2 * 1.0 * (2 / 3) / (1.0 + 2 / 3))


def test_levenshtein():
    assert levenshtein([1, 2, 3], [1, 2, 3]) == 0
    assert levenshtein([], [4, 5]) == 2
    # kitten -> sitting
    assert levenshtein([ord(c) for c in "kitten"], [ord(c) for c in "sitting"]) == 3


def test_edit_is_averaged_per_video_not_per_frame():
    long_truth = np.repeat([0, 1, 2], 100)
    short_truth = np.zeros(10, dtype=int)
    short_pred = np.array([0, 0, 0, 1, 0, 0, 0, 0, 0, 0])
    scores = segmentation_scores([long_truth, short_pred], [long_truth, short_truth])
    assert scores["edit"] == pytest.approx((1.0 + 1 / 3) / 2)
    assert scores["videos"] == 2
    # frame accuracy pools the frames: 309 of 310 right
    assert scores["frame_accuracy"] == pytest.approx(309 / 310)
    assert set(scores) >= {"f1@10", "f1@25", "f1@50"}


def test_lengths_must_match():
    with pytest.raises(ValueError, match="frames"):
        frame_accuracy(np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError):
        segmentation_scores([np.zeros(3)], [])


def test_outcome_accuracy_and_progress_curve():
    assert outcome_accuracy([0, 1, 2, 2], [0, 1, 1, 2]) == pytest.approx(0.75)
    # trial 1 right from its second half on, trial 2 always right
    correct = [np.array([False] * 5 + [True] * 5), np.ones(20, dtype=bool)]
    edges, acc = accuracy_by_progress(correct, bins=4)
    np.testing.assert_allclose(edges, [0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(acc, [0.5, 0.5, 1.0, 1.0])
