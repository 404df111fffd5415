"""The expectations detector: violations at exact times, margins, tare, order and durations."""

from __future__ import annotations

import numpy as np
import pytest
from taskmon_plugins.expectations import ExpectationDetector
from taskmon_plugins.expectations.signals import signal_reader

from taskmon.detectors.contract import replay
from taskmon.detectors.discovery import detector_class
from taskmon.detectors.frames import replay_trial
from taskmon.errors import TaskModelError
from taskmon.task.model import TaskModel
from taskmon.trial.trial import GRIPPER, JOINT_POSITIONS, WRENCH, Stream, Trial

DT = 0.1  # 10 Hz: frame i is at t = i / 10


def make_task(**changes) -> TaskModel:
    data = {
        "schema_version": 1,
        "task": "pick_carry",
        "robot": {"name": "toy", "urdf": "bundled:mobile_manipulator"},
        "modalities": ["wrench", "gripper", "joints"],
        "actions": [
            {"id": 1, "name": "approach", "duration": {"max": 3.0}},
            {"id": 2, "name": "grasp", "duration": {"min": 1.0, "max": 5.0},
             "expectations": [
                 {"name": "gripper_closes", "signal": "gripper", "above": 0.25, "when": "eventually",
                  "within_s": 1.0},
                 {"name": "closed_at_end", "signal": "gripper", "above": 0.25, "when": "at_end"}]},
            {"id": 3, "name": "carry",
             "expectations": [
                 {"name": "holding", "signal": "gripper", "above": 0.25},
                 {"name": "book_weight", "signal": "wrench.fz", "above": 3.0, "tare": True, "after_s": 0.2},
                 {"name": "no_collision", "signal": "force", "below": 40.0},
                 {"name": "arm_up", "signal": "joint.lift", "above": 0.1}]},
            {"id": 4, "name": "place"},
        ],
        "failure_modes": [{"name": "drop", "class_id": 1, "actions": ["carry"], "description": "book dropped",
                           "signatures": ["holding", "book_weight"]}],
    }
    data.update(changes)
    return TaskModel.model_validate(data)


def make_trial(segments: list[tuple[int, int]], fz: np.ndarray | None = None, gripper: np.ndarray | None = None,
               bias: float = 0.0, lift: float = 0.3) -> Trial:
    """Frames at 10 Hz; ``segments`` = (action id, frame count). Nominal signals unless given."""
    actions = np.concatenate([np.full(n, a) for a, n in segments])
    m = len(actions)
    times = np.arange(m) * DT
    if gripper is None:
        gripper = np.where(np.isin(actions, [3, 4]), 0.5, -0.5)
        grasp = np.flatnonzero(actions == 2)
        if len(grasp):
            gripper[grasp[len(grasp) // 2]:grasp[-1] + 1] = 0.5
    if fz is None:
        fz = np.where(actions == 3, 8.0, 0.0)
    wrench = np.zeros((m, 6))
    wrench[:, 2] = fz + bias
    joints = np.column_stack([np.zeros(m), np.full(m, lift)])
    return Trial(name="t", frame_times=times, actions=actions,
                 streams={WRENCH: Stream(times, wrench), GRIPPER: Stream(times, gripper),
                          JOINT_POSITIONS: Stream(times, joints)},
                 joint_names=("base", "lift"))


def run(detector: ExpectationDetector, trial: Trial):
    """Feed a trial as the monitor does: frame scores, plus action_ended/trial_ended at boundaries."""
    frames, ends = [], []
    previous = None
    context = None
    for context in replay_trial(detector.task, trial, with_frames=False, on_start=detector.reset):
        action = context.action
        if previous is not None and previous.id != action.id:
            ends.append((previous.name, detector.action_ended(previous, context)))
        frames.append((context.time, action.name, detector.score(context)))
        previous = action
    ends.append((previous.name, detector.trial_ended(context)))
    return frames, ends


NOMINAL = [(1, 20), (2, 20), (3, 40), (4, 10)]


def first_violation(frames, name):
    for t, action, score in frames:
        if name in score.details.get("violations", []):
            return t, action, score
    return None


def test_nominal_trial_has_no_violation_and_scores_zero():
    detector = ExpectationDetector(make_task())
    frames, ends = run(detector, make_trial(NOMINAL))
    assert all(s.value == 0.0 and not s.alarm and s.normalised == 0.0 for _, _, s in frames)
    assert all(s.value == 0.0 for _, s in ends)
    assert len(ends) == 4


def test_drop_during_carry_flagged_at_the_exact_frame_with_margin():
    trial = make_trial(NOMINAL)
    drop = 42  # t = 4.2 s, carry started at frame 40 (t = 4.0 s)
    fz = trial.streams[WRENCH].values[:, 2].copy()
    fz[drop:80] = 1.2
    grip = trial.streams[GRIPPER].values[:, 0].copy()
    grip[drop + 3:80] = -0.5
    trial = make_trial(NOMINAL, fz=fz, gripper=grip)
    frames, _ = run(ExpectationDetector(make_task()), trial)
    t, action, score = first_violation(frames, "book_weight")
    assert t == pytest.approx(4.2) and action == "carry"
    assert score.alarm and score.normalised >= 1.0
    assert score.failure_mode is None
    assert ("expectation 'book_weight': wrench.fz (tared) = 1.20 N, expected above 3.00 N (margin -1.80 N) "
            "at t=4.20 s in action 'carry'") in score.evidence
    item = score.details["items"][0]
    assert item["margin"] == pytest.approx(-1.8) and item["bound"] == 3.0 and item["action"] == "carry"
    t, _, score = first_violation(frames, "holding")
    assert t == pytest.approx(4.5)
    assert score.details["violations"] == ["holding", "book_weight"]
    # frames before the drop hold
    assert all(s.value == 0.0 for t, _, s in frames if t < 4.2 - 1e-9)


def test_after_s_ignores_the_start_of_the_action():
    trial = make_trial(NOMINAL, fz=np.where(np.arange(90) >= 42, 0.0, 0.0) + np.where(
        (np.arange(90) >= 42) & (np.arange(90) < 80), 8.0, 0.0))
    frames, _ = run(ExpectationDetector(make_task()), trial)
    # fz only rises at 4.2 s, but book_weight is ignored for 0.2 s after carry starts at 4.0 s
    assert first_violation(frames, "book_weight") is None


def test_tare_subtracts_the_reading_at_trial_start():
    task = make_task()
    biased = make_trial(NOMINAL, fz=np.where(np.repeat([1, 2, 3, 4], [20, 20, 40, 10]) == 3, 1.2, 0.0), bias=10.0)
    frames, _ = run(ExpectationDetector(task), biased)
    t, _, score = first_violation(frames, "book_weight")  # raw 11.2 N, tared 1.2 N
    assert t == pytest.approx(4.2)
    assert score.details["items"][0]["value"] == pytest.approx(1.2)
    untared = task.model_copy(deep=True)
    untared.actions[2].expectations[1].tare = False
    frames, _ = run(ExpectationDetector(untared), biased)
    assert first_violation(frames, "book_weight") is None


def test_force_magnitude_bound():
    fz = np.where(np.repeat([1, 2, 3, 4], [20, 20, 40, 10]) == 3, 8.0, 0.0)
    fz[60] = 55.0  # a collision spike at t = 6.0 s
    frames, _ = run(ExpectationDetector(make_task()), make_trial(NOMINAL, fz=fz))
    t, _, score = first_violation(frames, "no_collision")
    assert t == pytest.approx(6.0)
    assert score.details["items"][0]["margin"] == pytest.approx(-15.0)
    assert sum("no_collision" in s.details["violations"] for _, _, s in frames) == 1


def test_joint_signal_by_name():
    frames, _ = run(ExpectationDetector(make_task()), make_trial(NOMINAL, lift=0.05))
    t, action, score = first_violation(frames, "arm_up")
    assert t == pytest.approx(4.0) and action == "carry"
    assert "joint.lift = 0.05, expected above 0.10" in score.evidence


def test_order_violation_when_an_action_is_skipped():
    trial = make_trial([(1, 20), (3, 40), (4, 10)])
    frames, _ = run(ExpectationDetector(make_task()), trial)
    t, action, score = first_violation(frames, "action_order")
    assert t == pytest.approx(2.0) and action == "carry"
    assert "action 'carry' followed 'approach'" in score.evidence
    # flagged while the out-of-order action runs, not in the next (allowed) one
    assert all("action_order" in s.details["violations"] for _, a, s in frames if a == "carry")
    assert not any("action_order" in s.details["violations"] for _, a, s in frames if a == "place")


def test_order_violation_when_the_task_starts_with_a_wrong_action():
    frames, _ = run(ExpectationDetector(make_task()), make_trial([(2, 20), (3, 10)]))
    t, action, score = first_violation(frames, "action_order")
    assert t == 0.0 and action == "grasp" and "started the task" in score.evidence


def test_duration_too_long_flagged_as_soon_as_exceeded():
    trial = make_trial([(1, 36), (2, 20), (3, 40), (4, 10)])  # approach runs 3.5 s, max 3.0 s
    frames, _ = run(ExpectationDetector(make_task()), trial)
    t, action, score = first_violation(frames, "duration_too_long")
    assert t == pytest.approx(3.1) and action == "approach"
    assert score.details["items"][0]["margin"] == pytest.approx(-0.1)
    assert sum("duration_too_long" in s.details["violations"] for _, _, s in frames) == 5  # 3.1 .. 3.5


def test_duration_too_short_at_action_end():
    trial = make_trial([(1, 20), (2, 6), (3, 40), (4, 10)])  # grasp lasts 0.6 s (2.0 -> 2.6), min 1.0
    _, ends = run(ExpectationDetector(make_task()), trial)
    name, score = ends[1]
    assert name == "grasp" and "duration_too_short" in score.details["violations"]
    item = next(i for i in score.details["items"] if i["expectation"] == "duration_too_short")
    assert item["margin"] == pytest.approx(-0.4) and item["time"] == pytest.approx(2.6)
    assert "lasted 0.60 s, expected at least 1.00 s" in score.evidence


def test_eventually_missed_at_the_deadline_and_at_end():
    grip = np.where(np.repeat([1, 2, 3, 4], [20, 20, 40, 10]) >= 3, 0.5, -0.5)
    grip[20:40] = 0.0  # the gripper never closes during grasp (partially closed)
    frames, ends = run(ExpectationDetector(make_task()), make_trial(NOMINAL, gripper=grip))
    t, action, score = first_violation(frames, "gripper_closes")
    assert t == pytest.approx(3.1) and action == "grasp"  # grasp starts at 2.0 s, within 1.0 s
    assert score.details["items"][0]["margin"] == pytest.approx(-0.25)
    assert "never came above 0.25 within 1.00 s" in score.evidence
    name, end = ends[1]
    assert name == "grasp" and end.details["violations"] == ["closed_at_end"]
    assert "gripper = 0.00 at the end of the action" in end.evidence


def test_eventually_in_an_action_shorter_than_the_deadline_is_reported_at_its_end():
    grip = np.full(20 + 5 + 40 + 10, -0.5)
    grip[25:] = 0.5
    frames, ends = run(ExpectationDetector(make_task()), make_trial([(1, 20), (2, 5), (3, 40), (4, 10)],
                                                                     gripper=grip))
    assert first_violation(frames, "gripper_closes") is None
    assert set(ends[1][1].details["violations"]) == {"duration_too_short", "gripper_closes", "closed_at_end"}


def test_calibration_is_fixed_and_needs_no_fit():
    detector = ExpectationDetector(make_task())
    assert detector.calibrate([make_trial(NOMINAL)], 0.05).default.threshold == 1.0
    assert detector.calibration.target_fpr == 0.05
    assert detector.calibrated(0.0, 3).normalised == 0.0 and not detector.calibrated(0.0, 3).alarm
    assert detector.calibrated(1.0, 3).alarm


def test_replay_and_entry_point():
    assert detector_class("expectations") is ExpectationDetector
    detector = ExpectationDetector(make_task())
    scores = [s for _, s in replay(detector, make_trial(NOMINAL))]
    assert len(scores) == 90 and all(s.value == 0.0 for s in scores)
    assert detector.needed_modalities() == ("gripper", "joints", "wrench")


def test_save_and_load_roundtrip(tmp_path):
    detector = ExpectationDetector(make_task(), {"check_order": False})
    detector.save(tmp_path / "d")
    loaded = ExpectationDetector.load(tmp_path / "d", make_task())
    assert loaded.config["check_order"] is False and loaded.calibration.default.threshold == 1.0


def test_missing_stream_is_no_opinion_and_unknown_signal_is_an_error():
    trial = make_trial(NOMINAL)
    del trial.streams[WRENCH]
    frames, _ = run(ExpectationDetector(make_task()), trial)
    assert all(s.value == 0.0 for _, _, s in frames)
    with pytest.raises(TaskModelError):
        signal_reader("pressure")


def test_end_of_action_checks_reach_the_monitors_report():
    from taskmon.monitor.offline import monitor_trial

    task = make_task()
    trial = make_trial([(1, 20), (2, 6), (3, 40), (4, 10)])  # grasp lasts 0.6 s, min 1.0 s
    report = monitor_trial(task, [ExpectationDetector(task)], trial)
    grasp = next(a for a in report.actions if a.name == "grasp")
    assert grasp.verdict != "nominal"
    words = " ".join(e for d in grasp.detectors for e in d.evidence)
    assert "lasted 0.60 s, expected at least 1.00 s (margin -0.40 s)" in words
    assert all(a.verdict == "nominal" for a in report.actions if a.name != "grasp")


def test_drop_in_a_simulated_trial_is_flagged_at_the_first_frame_the_force_falls():
    simulator = pytest.importorskip("taskmon.simulator")
    from taskmon.task import load_task

    task = load_task("bookshelf_place")
    trial = simulator.simulate_trial(task, rng=3, failure="book_dropped", keep_frames=False)
    detector = ExpectationDetector(task)
    frames, _ = run(detector, trial)
    rule = next(e for a in task.actions for e in a.expectations if e.name == "holding_book_force")
    action = next(a for a in task.actions if rule in a.expectations)
    fz = trial.per_frame(WRENCH)[:, 2] - (trial.per_frame(WRENCH)[0, 2] if rule.tare else 0.0)
    segments = [(a, s, e) for a, s, e in trial.action_segments() if a == action.id]
    expected = None
    for _, s, e in segments:
        start = trial.frame_times[s]
        for i in range(s, e + 1):
            if trial.frame_times[i] - start >= rule.after_s - 1e-9 and fz[i] < rule.above:
                expected = i
                break
        if expected is not None:
            break
    assert expected is not None, "the simulated drop must show in the wrench"
    t, name, score = first_violation(frames, "holding_book_force")
    assert t == pytest.approx(trial.frame_times[expected]) and name == action.name
    item = next(i for i in score.details["items"] if i["expectation"] == "holding_book_force")
    assert item["margin"] == pytest.approx(fz[expected] - rule.above)
    nominal = simulator.simulate_trial(task, rng=3, failure=None, keep_frames=False)
    frames, ends = run(ExpectationDetector(task), nominal)
    assert all(s.value == 0.0 for _, _, s in frames) and all(s.value == 0.0 for _, s in ends)
