"""Fusion strategies and verdicts on constructed scores."""

from __future__ import annotations

import math

import pytest
from toy_monitoring import toy_task

from taskmon.common import NOMINAL, UNKNOWN_FAILURE
from taskmon.monitor.fusion import (
    Fired,
    FusionConfig,
    Persistence,
    action_verdict,
    choose_failure_mode,
    expectation_names,
    fuse,
    persistent_onset,
)

SCORES = {"a": 0.2, "b": 1.4, "c": 0.6}


def test_max_and_mean():
    assert fuse(SCORES, FusionConfig("max")) == pytest.approx(1.4)
    assert fuse(SCORES, FusionConfig("mean")) == pytest.approx(0.7333333)


def test_k_of_n_alarms_exactly_when_k_detectors_alarm():
    config = FusionConfig("k_of_n", k=2)
    assert fuse(SCORES, config) == pytest.approx(0.6)  # only one alarm: below 1
    assert fuse({**SCORES, "c": 1.1}, config) == pytest.approx(1.1)  # two alarms: the 2nd largest
    assert fuse({"a": 1.5}, config) == pytest.approx(1.5)  # fewer opinions than k: all of them


def test_weighted_uses_detector_weights():
    config = FusionConfig("weighted", weights={"a": 0.0, "b": 3.0, "c": 1.0})
    assert fuse(SCORES, config) == pytest.approx((3 * 1.4 + 0.6) / 4)
    assert fuse({"a": 2.0}, FusionConfig("weighted", weights={"a": 0.0})) == pytest.approx(2.0)


def test_binary_threshold_kinematic_alarm_forces_one_else_half_the_learned_score():
    config = FusionConfig("binary_threshold", kinematic=frozenset({"camera", "body"}))
    assert fuse({"camera": 1.0, "body": 0.1, "flow": 0.2}, config) == 1.0
    assert fuse({"camera": 0.9, "body": 0.1, "flow": 1.6}, config) == pytest.approx(0.8)  # e_o / (2 max)
    assert fuse({"camera": 0.9, "body": 0.1, "flow": 1.6, "hmm": 2.4}, config) == pytest.approx(1.0)
    assert fuse({"camera": 0.9, "body": 0.4}, config) == pytest.approx(0.45)


def test_nan_opinions_are_left_out():
    assert fuse({"a": math.nan, "b": 0.5}, FusionConfig("mean")) == pytest.approx(0.5)
    assert math.isnan(fuse({"a": math.nan}, FusionConfig("max")))
    assert math.isnan(fuse({}, FusionConfig("max")))


def test_unknown_strategy_is_refused():
    with pytest.raises(ValueError, match="unknown fusion strategy"):
        FusionConfig("vote")


def test_config_from_task_reads_weights_and_kinematic_flags():
    task = toy_task(detectors=[{"type": "x", "name": "cam", "kinematic": True, "weight": 2.0}, {"type": "y"}],
                    fusion={"strategy": "k_of_n", "k": 2, "min_duration_s": 0.3})
    config = FusionConfig.from_task(task)
    assert config.strategy == "k_of_n" and config.k == 2 and config.min_duration_s == 0.3
    assert config.weights == {"cam": 2.0, "y": 1.0} and config.kinematic == {"cam"}


def test_persistence_needs_a_run_of_min_duration_and_keeps_its_start_as_onset():
    times = [i * 0.1 for i in range(12)]
    fused = [0, 1.2, 0.5, 1.1, 1.2, 1.3, math.nan, 1.4, 1.5, 0.2, 0, 0]
    assert persistent_onset(times, fused, 0.0) == 1
    assert persistent_onset(times, fused, 0.35) == 3  # the frame-1 blip is too short; NaN does not break the run
    assert persistent_onset(times, fused, 1.0) is None
    run = Persistence(0.2)
    confirmed = [run.update(t, i, v) for i, (t, v) in enumerate(zip(times, fused))]
    assert confirmed.index(True) == 5 and run.onset_index == 3 and run.confirmed_at == pytest.approx(0.5)


def test_failure_mode_hint_wins_when_allowed_in_the_action():
    task = toy_task()
    fired = [Fired("weight", 1.0, 2.0), Fired("clip", 2.0, 1.5, failure_mode="collision")]
    mode, how = choose_failure_mode(task, "carry", fired)
    assert mode.name == "collision" and how == "hint"
    mode, how = choose_failure_mode(task, "place", [Fired("x", 1.0, 2.0, failure_mode="drop")])
    assert mode.name == "collision" and how == "only mode"  # drop is not possible in place


def test_signatures_match_detectors_and_expectations():
    task = toy_task()
    mode, how = choose_failure_mode(task, "carry", [Fired("weight", 1.0, 2.0)])
    assert (mode.name, how) == ("drop", "signature")
    mode, how = choose_failure_mode(task, "carry", [Fired("expectations", 1.0, 2.0, expectations=("bump",))])
    assert (mode.name, how) == ("collision", "signature")
    assert choose_failure_mode(task, "carry", [Fired("other", 1.0, 2.0)]) == (None, "")
    assert choose_failure_mode(task, "reach", [Fired("weight", 1.0, 2.0)]) == (None, "")


def test_action_verdict_words_onset_and_confidence():
    task = toy_task()
    fired = [Fired("weight", 4.5, 3.0, evidence=("wrench.fz = 0.1 N, expected -10.0 N",))]
    verdict = action_verdict(task, "carry", 3.0, 5.9, failed=True, onset=4.5, peak_fused=3.0, fired=fired)
    assert verdict.verdict == "drop" and verdict.onset == 4.5 and verdict.contributing == ("weight",)
    assert "1.50 s into the action" in verdict.explanation and "wrench.fz = 0.1 N" in verdict.explanation
    assert verdict.explanation.endswith("Recovery: pick the book up again")
    assert verdict.confidence == pytest.approx(1 - 0.5 / 3.0)
    weaker = action_verdict(task, "carry", 3.0, 5.9, failed=True, onset=4.5, peak_fused=1.0, fired=fired)
    assert weaker.confidence < verdict.confidence
    unknown = action_verdict(task, "reach", 0, 2, failed=True, onset=1.0, peak_fused=2.0, fired=fired)
    assert unknown.verdict == UNKNOWN_FAILURE
    nominal = action_verdict(task, "carry", 3.0, 5.9, failed=False, onset=None, peak_fused=0.4, fired=[])
    assert nominal.verdict == NOMINAL and nominal.confidence == pytest.approx(0.8)


def test_expectation_names_from_the_shapes_plugins_use():
    assert expectation_names({"violations": ["holding", "book_weight", "holding"]}) == ("holding", "book_weight")
    assert expectation_names({"expectation": "a", "violations": [{"expectation": "b"}]}) == ("a", "b")
    assert expectation_names({}) == ()
