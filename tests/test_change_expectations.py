"""Expectations about change: a signal against its value at the action start, a box against its starting size.

Issue 14: an item that comes apart or whose packaging opens while carried
was seen by no check of the bundled pick-and-place task (a load that falls
from 4 N to 2 N is still "above 1.2 N"), and a box dropped from the
person's hand in the human-to-robot handover was seen only at the end of
``interact``. Each rule here has a test that fails without it.
"""

from __future__ import annotations

import numpy as np
import pytest
from taskmon_plugins.expectations import ExpectationDetector
from test_object_expectations import (  # replayed as the monitor feeds a detector
    assert_positioned_error,
    first,
    names,
    run,
)

from taskmon.monitor.identification import Candidate
from taskmon.monitor.learned import LearnedIdentifier
from taskmon.simulator.dataset import simulate_trial
from taskmon.task.loading import load_task
from taskmon.task.model import FailureMode, TaskModel
from taskmon.trial.trial import GRIPPER, WRENCH, Stream, Trial

DT = 0.1


def carry_task(expectation: dict, objects: bool = False) -> TaskModel:
    data = {"schema_version": 1, "task": "carry", "robot": {"name": "toy", "urdf": "bundled:mobile_manipulator"},
            "modalities": ["wrench", "gripper"],
            "actions": [{"id": 1, "name": "lift"}, {"id": 2, "name": "carry", "expectations": [expectation]}]}
    if objects:
        data["robot"]["camera"] = {"frame": "head_camera_optical", "width": 100, "height": 100,
                                   "intrinsics": {"fx": 80, "fy": 80, "cx": 50, "cy": 50}}
        data["modalities"].append("video")
        data["objects"] = ["item", "end_effector"]
    return TaskModel.model_validate(data)


def carry_trial(fz: np.ndarray, boxes: dict[str, np.ndarray] | None = None) -> Trial:
    """10 Hz: lift for 5 frames, then carry."""
    m = len(fz)
    times = np.arange(m) * DT
    wrench = np.zeros((m, 6))
    wrench[:, 2] = fz
    return Trial(name="t", frame_times=times, actions=np.where(np.arange(m) < 5, 1, 2),
                 streams={WRENCH: Stream(times, wrench), GRIPPER: Stream(times, np.zeros(m))},
                 object_boxes=boxes or {})


def load(start: float, after: float, m: int = 20, at: int = 12) -> np.ndarray:
    """A load of ``start`` N from the carry's first frame (frame 5) that becomes ``after`` N at frame ``at``."""
    fz = np.zeros(m)
    fz[5:] = start
    fz[at:] = after
    return fz


# -- relative_to: action_start ------------------------------------------------------------------------------
KEPT = {"name": "load_kept", "signal": "wrench.fz", "relative_to": "action_start", "change": "ratio",
        "above": 0.65}


def test_a_load_that_loses_half_its_weight_is_caught_against_its_start_value() -> None:
    detector = ExpectationDetector(carry_task(KEPT))
    found = run(detector, carry_trial(load(4.0, 2.0)))  # a part fell off: still far above any fixed 1.2 N floor
    hit = first(found, "load_kept")
    assert hit["action"] == "carry" and hit["trial_time"] == pytest.approx(1.2)
    assert hit["value"] == pytest.approx(0.5) and hit["margin"] == pytest.approx(-0.15)
    assert "wrench.fz / its action-start value = 0.5" in hit["sentence"]
    # a heavier item carried steadily, or one that keeps 80 % of its load, holds
    assert names(run(detector, carry_trial(load(6.0, 6.0)))) == set()
    assert names(run(detector, carry_trial(load(4.0, 3.2)))) == set()


def test_the_difference_since_the_action_start_and_after_s() -> None:
    rule = {"name": "load_kept", "signal": "wrench.fz", "relative_to": "action_start", "above": -1.0,
            "after_s": 0.3}
    detector = ExpectationDetector(carry_task(rule))
    # the reference is the first reading after after_s (frame 8, 0.3 s into the carry): the settling before it
    # does not count, the drop after it does
    fz = load(9.0, 3.0, at=12)
    fz[5:8] = 20.0
    hit = first(run(detector, carry_trial(fz)), "load_kept")
    assert hit["value"] == pytest.approx(-6.0) and hit["unit"] == "N"
    assert "change since the action start" in hit["sentence"]
    fz[12:] = 8.5
    assert names(run(detector, carry_trial(fz))) == set()


def test_a_ratio_to_a_zero_start_has_no_opinion() -> None:
    detector = ExpectationDetector(carry_task(KEPT))
    assert names(run(detector, carry_trial(load(0.0, 5.0)))) == set()


@pytest.mark.parametrize("entry, message", [
    ("{name: x, signal: wrench.fz, change: ratio, above: 0.5}", r"'change: ratio' needs 'relative_to: action_start'"),
    ("{name: x, signal: wrench.fz, relative_to: action_start, above: learn}", r"cannot be learned"),
    ("{name: x, signal: wrench.fz, relative_to: trial_start, above: 0.5}", r"relative_to: Input should be"),
    ("{name: x, object: object, predicate: keeps_size, by_px: 3}", r"'by_px' does not apply to predicate 'keeps_size'"),
    ("{name: x, object: object, predicate: keeps_size, within_fraction: 0}", r"within_fraction"),
])
def test_bad_change_expectations_are_positioned_errors(tmp_path, entry: str, message: str) -> None:
    assert_positioned_error(tmp_path, entry, message, "wrench")


# -- keeps_size -------------------------------------------------------------------------------------------------
SHAPE = {"name": "keeps_shape", "object": "item", "predicate": "keeps_size", "relative_to": "end_effector",
         "within_fraction": 0.3}


def boxes(m: int, grow_from: int, grow: float, camera_zoom: float = 1.0) -> dict[str, np.ndarray]:
    """A 10x20 item under a 10x10 gripper; from ``grow_from`` the item's height grows by ``grow``, and
    everything by ``camera_zoom`` (the camera comes closer)."""
    k = np.arange(m)
    zoom = np.where(k >= grow_from, camera_zoom, 1.0)
    height = 20 * np.where(k >= grow_from, 1 + grow, 1.0) * zoom
    item = np.c_[np.full(m, 40.0), np.full(m, 50.0), 40 + 10 * zoom, 50 + height]
    gripper = np.c_[np.full(m, 40.0), np.full(m, 40.0), 40 + 10 * zoom, 40 + 10 * zoom]
    return {"item": item, "end_effector": gripper}


def test_an_item_whose_box_grows_against_the_gripper_breaks_keeps_size() -> None:
    detector = ExpectationDetector(carry_task(SHAPE, objects=True))
    found = run(detector, carry_trial(load(4.0, 4.0), boxes(20, 12, 0.5)))  # the lid swings open
    hit = first(found, "keeps_shape")
    assert hit["trial_time"] == pytest.approx(1.2) and hit["value"] == pytest.approx(0.5)
    assert hit["unit"] == "fraction" and "the box of object 'item' changed size by 50 % relative to 'end_effector'" in hit["sentence"]
    # the camera coming closer scales both boxes: no change relative to the gripper
    assert names(run(detector, carry_trial(load(4.0, 4.0), boxes(20, 12, 0.0, camera_zoom=1.6)))) == set()
    # without relative_to the same zoom is a change
    alone = ExpectationDetector(carry_task({**SHAPE, "relative_to": None}, objects=True))
    assert names(run(alone, carry_trial(load(4.0, 4.0), boxes(20, 12, 0.0, camera_zoom=1.6)))) == {"keeps_shape"}


# -- the bundled tasks on the simulator ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def pick() -> TaskModel:
    return load_task("armbench_pick_place")


def test_deconstruction_loses_load_and_grows_the_item_box(pick: TaskModel) -> None:
    detector = ExpectationDetector(pick)
    for seed in (0, 1):
        trial = simulate_trial(pick, seed, "deconstruction", video=False)
        found = run(detector, trial)
        apart = trial.labels.extra["apart_time"]
        for name in ("load_kept", "item_keeps_shape"):
            hit = first(found, name)
            assert apart <= hit["trial_time"] < apart + 0.5 and hit["action"] in ("move_destination", "wait")
        assert pick.failure_mode_by_name("deconstruction").signatures == ["video_classifier", "load_kept",
                                                                          "item_keeps_shape"]


def test_open_packaging_grows_the_item_box_and_keeps_the_load(pick: TaskModel) -> None:
    detector = ExpectationDetector(pick)
    for seed in (0, 1, 2):
        trial = simulate_trial(pick, seed, "open", video=False)
        found = run(detector, trial)
        hit = first(found, "item_keeps_shape")
        assert trial.labels.extra["open_time"] <= hit["trial_time"] < trial.labels.extra["open_time"] + 0.5
        assert "load_kept" not in names(found)


def test_the_new_checks_stay_quiet_on_nominal_and_other_failures(pick: TaskModel) -> None:
    detector = ExpectationDetector(pick)
    for seed in (3, 4):
        assert names(run(detector, simulate_trial(pick, seed, None, video=False))) == set()
    assert not {"load_kept", "item_keeps_shape"} & names(run(detector, simulate_trial(pick, 3, "placed_beside",
                                                                                         video=False)))


def test_an_object_dropped_from_the_persons_hand_is_caught_as_it_falls() -> None:
    task = load_task("handover_h2r")
    detector = ExpectationDetector(task)
    for seed in (0, 1):
        trial = simulate_trial(task, seed, "drop", video=False)
        hit = first(run(detector, trial), "object_in_hand")
        drop = trial.labels.extra["drop_time"]
        assert drop < hit["trial_time"] < drop + 0.5 and hit["action"] in ("approach", "interact")
    for outcome in (None, "no_approach", "no_release"):
        assert "object_in_hand" not in names(run(detector, simulate_trial(task, 2, outcome, video=False)))


# -- the learned identifier decides close calls only ---------------------------------------------------------------
def mode(name: str, class_id: int) -> FailureMode:
    return FailureMode(name=name, class_id=class_id, actions=["carry"], description=name, signatures=["x"])


def test_the_learned_identifier_does_not_overrule_clear_symbolic_evidence() -> None:
    # the learned model is sure of 'open' (it saw both of its examples in this action)
    identifier = LearnedIdentifier(["deconstruction", "open"], ["action:wait"], np.array([[0.0, 0.0], [4.0, 0.0]]))
    features = {"action:wait": 1.0}
    decon, opened = mode("deconstruction", 1), mode("open", 2)

    def ranked(open_score: float, open_held: tuple[str, ...] = ()) -> list[Candidate]:
        return [Candidate(decon, 1.25, 3.0, ("load_kept", "item_keeps_shape"), (), "signature", ""),
                Candidate(opened, open_score, 3.0, ("item_keeps_shape",), open_held, "signature", "")]

    # far less evidence for open (0.25 against 1.25): the task model's pick stands
    assert identifier.choose(features, ranked(0.25))[0] is decon
    # a close call (1.0 against 1.25): the learned model decides
    assert identifier.choose(features, ranked(1.0))[0] is opened
    # a close call, but a check open lists held while none of deconstruction's did
    assert identifier.choose(features, ranked(1.0, ("load_kept",)))[0] is decon



def test_the_learned_identifier_leaves_an_unexplained_alarm_unexplained() -> None:
    """tabletop_bin_place seed 8117: a motion alarm in 'grasp' whose only candidate, grasp_missed, is contradicted
    ('item_grasped' held) scores 0 and the task model leaves it unknown_failure; the learned model, which saw
    grasp_missed's examples in 'grasp', must not pin it on that mode (it then persisted and hid the collision)."""
    identifier = LearnedIdentifier(["grasp_missed", "collision"], ["action:grasp"], np.array([[4.0, 0.0], [0.0, 0.0]]))
    missed, bump = mode("grasp_missed", 1), mode("collision", 2)
    contradicted = Candidate(missed, 0.0, 1.5, ("motion_expectation",), ("item_grasped",), "signature", "")
    assert identifier.choose({"action:grasp": 1.0}, [contradicted]) is None
    # with evidence for a mode the task model does not contradict, the learned model still decides close calls
    backed = Candidate(bump, 1.0, 1.5, ("motion_expectation",), (), "signature", "")
    assert identifier.choose({"action:grasp": 1.0}, [backed, contradicted])[0] is bump


def action_report(name: str, start: float, verdict: str, score: float):
    """A finished action's report as the trial verdict reads it: its verdict and that mode's score."""
    from taskmon.report.model import ActionReport, ModeCandidate

    return ActionReport(id=0, name=name, start=start, end=start + 0.5, start_frame=0, end_frame=1, verdict=verdict,
                        confidence=0.8, candidates=[ModeCandidate(name=verdict, score=score, reason="...")])

# -- the trial's verdict: a lasting failure an expectation backs outranks an earlier passing one on motion alone ----
def test_a_later_lasting_failure_backed_by_an_expectation_names_the_trial_over_an_earlier_motion_alarm() -> None:
    from taskmon.monitor.monitor import _trial_failure

    approach, place = action_report("approach", 1.0, "external_push", 1.0), action_report("place", 2.0, "nominal", 0.0)
    retract = action_report("retract", 3.6, "book_falls", 1.1)
    actions, failed = [approach, place, retract], [approach, retract]
    checked = frozenset({("retract", 3.6)})  # book_in_view failed in the retract; the approach saw motion only
    lasting = frozenset({"book_falls"})
    assert _trial_failure(actions, failed, checked, lasting) is retract
    assert _trial_failure(actions, failed, checked) is approach  # nothing declared lasting: the earliest stands
    # an earlier failure an expectation backs, or an earlier lasting one, still names the trial
    assert _trial_failure(actions, failed, checked | {("approach", 1.0)}, lasting) is approach
    assert _trial_failure(actions, failed, checked, lasting | {"external_push"}) is approach
    # a later lasting failure on motion alone does not outrank it
    assert _trial_failure(actions, failed, frozenset(), lasting) is approach


# -- the learned identifier learns from the failed action the labels point to -----------------------------------
def test_fit_learns_from_the_failed_action_where_the_labelled_failure_is() -> None:
    from types import SimpleNamespace

    from taskmon.pipeline.identify import _labelled_evidence
    from taskmon.trial.trial import Labels

    times = np.arange(60) * DT
    trial = Trial(name="t", frame_times=times, labels=Labels(outcome=1, outcome_name="book_falls",
                                                            anomalies=[(35, 59)]))
    early, late = {"sig:unexpected_motion:shelf": 1.0}, {"sig:book_in_view": 1.0}
    # a motion alarm in the approach (0.5-1.5 s), then the fall in the retract (3.0-5.9 s; labelled from 3.5 s)
    monitor = SimpleNamespace(failed_evidence=[("approach", early), ("retract", late)],
                              failed_spans=[(0.5, 1.5), (3.0, 5.9)])
    assert _labelled_evidence(trial, monitor) is late
    trial.labels.anomalies = []  # no onset labelled: the first failed action
    assert _labelled_evidence(trial, monitor) is early


def test_an_alarm_run_on_motion_alone_is_named_where_it_began() -> None:
    from taskmon.monitor.monitor import _trial_failure

    # a push in the approach; the place still sees the sway and its image motion scores higher as an occlusion
    approach, place = action_report("approach", 1.0, "external_push", 0.8), action_report("place", 1.9, "camera_occluded", 1.2)
    assert _trial_failure([approach, place], [approach, place]) is approach
    # where an expectation backs a later action of the run, that one
    assert _trial_failure([approach, place], [approach, place], frozenset({("place", 1.9)})) is place
