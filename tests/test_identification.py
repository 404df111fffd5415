"""Naming failures: lasting failures stay flagged, a learned identifier, calibrated confidence (issue 14)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from toy_monitoring import fitted_weight, toy_task, toy_trial

from taskmon.monitor.fusion import Fired, action_verdict
from taskmon.monitor.identification import CheckEvidence
from taskmon.monitor.learned import (
    ConfidenceCalibration,
    Identification,
    LearnedIdentifier,
    evidence_features,
    expected_calibration_error,
    fit_confidence,
    fit_identifier,
)
from taskmon.monitor.monitor import Monitor
from taskmon.monitor.offline import monitor_trial
from taskmon.observation import observations_from_trial
from taskmon.task.model import TaskModel


def lasting_task(**mode_changes) -> TaskModel:
    task = toy_task()
    data = task.model_dump()
    data["failure_modes"][0].update({"persists": True, **mode_changes})
    return TaskModel.model_validate(data)


def test_a_passing_failure_ends_with_its_action():
    task = toy_task()  # drop does not declare persists
    monitor = Monitor(task, [fitted_weight(task)])
    verdicts = [monitor.step(o) for o in observations_from_trial(toy_trial("drop", seed=12, drop_at=45))]
    report = monitor.finish()
    assert report.actions[3].name == "place" and report.actions[3].verdict == "nominal"
    assert max(v.fused for v in verdicts[60:]) < 1.0  # place looks nominal to the weight detector


def test_a_lasting_failure_keeps_the_trial_failed_and_later_actions_are_its_consequence():
    task = lasting_task()
    monitor = Monitor(task, [fitted_weight(task)])
    verdicts = [monitor.step(o) for o in observations_from_trial(toy_trial("drop", seed=12, drop_at=45))]
    report = monitor.finish()
    assert all(v.fused >= 1.0 and v.level == "error" for v in verdicts[45:])  # the world stays wrong
    assert all(v.fused < 1.0 for v in verdicts[:45])
    carry, place = report.actions[2], report.actions[3]
    assert carry.verdict == "drop" and carry.consequence_of is None and carry.identified_by == "symbolic"
    assert place.verdict == "drop" and place.consequence_of == "drop in carry"
    assert place.identified_by == "consequence" and "Consequence of drop during 'carry'" in place.explanation
    assert report.verdict == "drop" and report.failed_action == "carry" and report.onset == pytest.approx(4.5)
    assert "'place' ran in its consequence" in report.summary


def test_a_recovery_action_repairs_a_lasting_failure():
    task = lasting_task(repaired_by=["place"])
    monitor = Monitor(task, [fitted_weight(task)])
    verdicts = [monitor.step(o) for o in observations_from_trial(toy_trial("drop", seed=12, drop_at=45))]
    report = monitor.finish()
    assert all(v.fused >= 1.0 for v in verdicts[45:60])
    assert max(v.fused for v in verdicts[60:]) < 1.0 and report.actions[3].verdict == "nominal"


def test_repaired_by_names_must_be_actions():
    from taskmon.errors import TaskModelError
    from taskmon.task.loading import parse_task

    text = toy_task().model_dump_json()
    import json

    import yaml

    data = json.loads(text)
    data["failure_modes"][0]["repaired_by"] = ["pick_again"]
    with pytest.raises(TaskModelError, match=r"repaired_by.*unknown action 'pick_again'"):
        parse_task(yaml.safe_dump(data), "toy.yaml")


def two_lookalike_modes() -> TaskModel:
    """Two modes in 'carry' that list the same detector: the task model alone cannot tell them apart."""
    task = toy_task()
    data = task.model_dump()
    data["failure_modes"] = [
        {"name": "drop", "class_id": 1, "actions": ["carry"], "description": "the book fell",
         "signatures": ["weight"]},
        {"name": "slip", "class_id": 2, "actions": ["carry"], "description": "the book slid in the gripper",
         "signatures": ["weight"]},
    ]
    return TaskModel.model_validate(data)


def fired(check: str, frames: int = 10) -> Fired:
    return Fired("weight", 4.5, 3.0, None, (check,), (f"{check} deviated",), (CheckEvidence(check, 4.5, frames, 3.0),))


def test_the_learned_identifier_tells_apart_what_the_task_model_cannot():
    task = two_lookalike_modes()
    # labelled failures: drops show as a force jump, slips as a torque change (checks the YAML does not list)
    samples = []
    for mode, check in [("drop", "force_jump"), ("slip", "torque_change")] * 6:
        verdict = action_verdict(task, "carry", 3.0, 6.0, failed=True, onset=4.5, peak_fused=3.0,
                                 fired=[fired(check)])
        assert verdict.verdict == "drop"  # symbolic: a tie, the first mode listed wins
        samples.append((dict(verdict.features), mode))
    identifier = fit_identifier(samples)
    assert identifier is not None and identifier.examples == {"drop": 6, "slip": 6}
    for check, truth in [("force_jump", "drop"), ("torque_change", "slip")]:
        verdict = action_verdict(task, "carry", 3.0, 6.0, failed=True, onset=4.5, peak_fused=3.0,
                                 fired=[fired(check)], identifier=identifier)
        assert verdict.verdict == truth and verdict.identified_by == "learned"
        assert verdict.symbolic == "drop"
    # saved and loaded, it decides the same
    again = Identification.from_json(Identification(identifier=identifier).to_json()).identifier
    probs = again.probabilities(evidence_features([fired("torque_change")], {}, [], "carry"), ["drop", "slip"])
    assert probs["slip"] > 0.8


def test_a_mode_without_examples_keeps_the_symbolic_ranking():
    task = toy_task()  # drop (signature weight) and collision (signature bump) in carry
    identifier = LearnedIdentifier(["collision", "other"], ["sig:weight"], np.array([[5.0, 0.0], [0.0, 0.0]]))
    verdict = action_verdict(task, "carry", 3.0, 6.0, failed=True, onset=4.5, peak_fused=3.0,
                             fired=[fired("weight")], identifier=identifier)
    assert verdict.verdict == "drop" and verdict.identified_by == "signature"  # the model never saw a drop


def test_fit_identifier_needs_two_labelled_modes():
    assert fit_identifier([({"sig:a": 1.0}, "drop")] * 5) is None


def test_confidence_calibration_matches_how_often_verdicts_were_right():
    rng = np.random.default_rng(3)
    raw = rng.uniform(0.7, 0.95, 400)  # overconfident: right only half the time
    right = rng.random(400) < 0.5
    calibration = fit_confidence(raw, right)
    calibrated = [calibration(r) for r in raw]
    assert abs(np.mean(calibrated) - 0.5) < 0.05
    assert expected_calibration_error(calibrated, right) < expected_calibration_error(raw, right) / 3
    assert calibration.trials == 400 and calibration.right == int(right.sum())


def test_with_few_trials_the_calibration_stays_near_the_raw_confidence():
    calibration = fit_confidence([0.8, 0.9], [True, True])
    assert abs(calibration(0.8) - 0.8) < 0.1
    assert ConfidenceCalibration()(0.73) == pytest.approx(0.73)


def test_the_report_says_its_confidence_is_calibrated():
    task = toy_task()
    detector = fitted_weight(task)
    plain = monitor_trial(task, [detector], toy_trial("drop", seed=12, drop_at=45))
    assert not plain.confidence_calibrated
    halve = Identification(confidence=ConfidenceCalibration(a=0.0, b=0.0))  # always 0.5
    report = monitor_trial(task, [detector], toy_trial("drop", seed=12, drop_at=45), identification=halve)
    assert report.confidence_calibrated and report.confidence == pytest.approx(0.5)
    assert report.verdict == plain.verdict == "drop"
    assert math.isfinite(plain.confidence)


# -- a mode whose defining check held ----------------------------------------------------------------------
def _handover_modes():
    from taskmon.task.model import FailureMode

    shared = ["handover_released", "duration_too_long"]
    return [FailureMode(name="no_approach", class_id=1, actions=["interact"], description="the person never came",
                        signatures=["hand_reaches_object", *shared, "missing_motion:handover"]),
            FailureMode(name="no_grasp", class_id=2, actions=["interact"], description="came, did not take it",
                        signatures=[*shared, "video_classifier"])]


def _alarm(*checks: str) -> list[Fired]:
    evidence = tuple(CheckEvidence(c, 5.0, 10, 2.0) for c in checks)
    return [Fired("expectations", 5.0, 2.0, None, tuple(c for c in checks if ":" not in c), (), evidence)]


EXPECTATIONS = frozenset({"hand_reaches_object", "handover_released", "duration_too_long"})


def test_a_mode_whose_defining_check_held_is_not_named_on_evidence_it_shares():
    from taskmon.monitor.identification import Held, rank_failure_modes, top_mode, why_not

    modes = _handover_modes()
    # the person came (the hand reached the object): the shared timeout and the missing motion point to
    # no_approach on evidence count, but the check only no_approach lists held, so no_grasp is named
    fired = _alarm("handover_released", "duration_too_long", "missing_motion:handover")
    held = {"hand_reaches_object": Held(action="interact", end=7.4)}
    ranked = rank_failure_modes(modes, fired, held, EXPECTATIONS)
    assert ranked[1].mode.name == "no_approach" and ranked[1].score >= ranked[0].score  # as strong, ranked below
    assert top_mode(ranked)[0].name == "no_grasp"
    assert why_not(ranked) == ["not no_approach: 'hand_reaches_object' held in 'interact' (ended at 7.40 s)"]
    # without that check (still running, or never checked) the evidence count decides as before
    assert top_mode(rank_failure_modes(modes, fired, {}, EXPECTATIONS))[0].name == "no_approach"
    unfinished = {"hand_reaches_object": Held(action="interact", end=7.4, finished=False)}
    assert top_mode(rank_failure_modes(modes, fired, unfinished, EXPECTATIONS))[0].name == "no_approach"
    # the person never came: the check was violated, so it is evidence for no_approach
    fired = _alarm("hand_reaches_object", "handover_released", "duration_too_long")
    assert top_mode(rank_failure_modes(modes, fired, {}, EXPECTATIONS))[0].name == "no_approach"


def test_a_mode_with_another_defining_check_violated_is_not_demoted_by_one_that_held():
    from taskmon.monitor.identification import Held, rank_failure_modes, top_mode
    from taskmon.task.model import FailureMode

    modes = [FailureMode(name="book_falls", class_id=1, actions=["retract"], description="fell off the shelf",
                         signatures=["book_in_view", "book_stays_put", "motion_expectation"]),
             FailureMode(name="camera_occluded", class_id=2, actions=["retract"], description="camera covered",
                         signatures=["motion_expectation", "unexpected_motion:image"])]
    # the book held still while the gripper let go and fell only after: 'book_stays_put' held, 'book_in_view'
    # was violated; the fall is still named
    fired = [Fired("expectations", 4.0, 2.0, None, ("book_in_view",), (), (CheckEvidence("book_in_view", 4.0, 9, 2.0),)),
             Fired("motion_expectation", 3.8, 1.5, None, (), ())]
    held = {"book_stays_put": Held(action="release", end=3.6)}
    ranked = rank_failure_modes(modes, fired, held, frozenset({"book_in_view", "book_stays_put"}))
    assert top_mode(ranked)[0].name == "book_falls"


def test_an_alarm_run_is_named_where_a_violated_expectation_backs_the_mode_not_where_motion_alone_does():
    from taskmon.monitor.monitor import _trial_failure
    from taskmon.report.model import ActionReport, ModeCandidate

    def action(name, start, verdict, score):
        return ActionReport(id=0, name=name, start=start, end=start + 0.5, start_frame=0, end_frame=1,
                            verdict=verdict, confidence=0.8, candidates=[ModeCandidate(name=verdict, score=score,
                                                                                      reason="...")])

    place = action("place", 2.0, "nominal", 0.0)
    # the release sees the tipping book only as image motion (strong), the retract sees the book leave view
    release, retract = action("release", 3.0, "camera_occluded", 1.5), action("retract", 3.6, "book_falls", 1.1)
    actions = [place, release, retract]
    assert _trial_failure(actions, [release, retract]) is release  # by score alone
    assert _trial_failure(actions, [release, retract], frozenset({("retract", 3.6)})) is retract
    # a separate, earlier alarm run is still the trial's failure
    earlier = action("approach", 1.0, "external_push", 0.7)
    assert _trial_failure([earlier, place, release, retract], [earlier, release, retract],
                          frozenset({("retract", 3.6)})) is earlier
