"""Unmonitored is never nominal; a stalling detector is cut off; bad clocks are refused (issue 13, items 6-8)."""

from __future__ import annotations

import math
import threading
import time
from typing import ClassVar

import py_trees
import pytest
from py_trees.common import Status
from toy_monitoring import fitted_weight, toy_task, toy_trial

from taskmon.common import UNMONITORED, Level
from taskmon.detectors.contract import Detector, FrameContext, Score
from taskmon.monitor.monitor import Monitor
from taskmon.monitor.offline import monitor_trial
from taskmon.monitor.watchdog import Busy, CallRunner, Stalled
from taskmon.observation import Observation, observations_from_trial
from taskmon.tracking.guard import MonitorGuard


class StallingDetector(Detector):
    """Answers at once, except on the frames in ``STALL_ON``, where it sleeps ``STALL_S`` seconds."""

    name: ClassVar[str] = "toy_stalling"
    STALL_ON: ClassVar[set[int]] = set()
    STALL_S: ClassVar[float] = 0.4

    def score_frame(self, context: FrameContext) -> Score | None:
        if context.index in self.STALL_ON:
            time.sleep(self.STALL_S)
        return Score(0.0)


class SilentDetector(Detector):
    """Never has an opinion."""

    name: ClassVar[str] = "toy_silent"

    def score_frame(self, context: FrameContext) -> Score | None:
        return None


def test_call_runner_cuts_off_a_stall_and_refuses_calls_while_it_runs() -> None:
    runner = CallRunner("x", stall_after_s=0.05)
    assert runner(lambda a: a + 1, 1) == 2
    release = threading.Event()
    with pytest.raises(Stalled):
        runner(release.wait, 5.0)
    assert runner.busy
    with pytest.raises(Busy):
        runner(lambda: 1)
    release.set()
    deadline = time.time() + 2.0
    while runner.busy and time.time() < deadline:
        time.sleep(0.01)
    assert not runner.busy and runner(lambda: "again") == "again"  # a fresh thread takes over
    with pytest.raises(ZeroDivisionError):
        runner(lambda: 1 / 0)  # errors come back as they were raised
    runner.close()


def test_a_stalling_detector_is_cut_off_recorded_and_isolated(monkeypatch) -> None:
    task = toy_task()
    monkeypatch.setattr(StallingDetector, "STALL_ON", {10, 20, 30, 40})
    monkeypatch.setattr(StallingDetector, "STALL_S", 0.3)
    stalling = StallingDetector(task, instance_name="stalling")
    monitor = Monitor(task, [fitted_weight(task), stalling], stall_after_ms=50, max_stalls=3, slow_frames=100)
    started = time.perf_counter()
    verdicts = []
    for obs in observations_from_trial(toy_trial(drop_at=45)):
        verdicts.append(monitor.step(obs))
        if obs.index in (10, 20):
            time.sleep(0.35)  # let the stalled call return, so the next stall is a stall of its own
    report = monitor.finish()
    elapsed = time.perf_counter() - started
    assert "stalling" not in verdicts[10].scores and "weight" in verdicts[10].scores  # scored without it
    assert "stalling" in verdicts[11].scores or "stalling" in verdicts[21].scores  # it came back in between
    assert [s.frame for s in report.health.stalls] == [10, 20, 30]
    assert all(s.detector == "stalling" and s.waited_s == pytest.approx(0.05) for s in report.health.stalls)
    assert "stalled" in report.health.degraded["stalling"]
    assert report.verdict == "drop"  # the other detector still found the failure
    assert elapsed < 0.3 * 4 + 2 * 0.35  # never waited a whole stall


def test_a_call_that_never_returns_isolates_the_detector_after_slow_frames(monkeypatch) -> None:
    task = toy_task()
    monkeypatch.setattr(StallingDetector, "STALL_ON", {5})
    monkeypatch.setattr(StallingDetector, "STALL_S", 1.0)
    monitor = Monitor(task, [fitted_weight(task), StallingDetector(task)], stall_after_ms=20, slow_frames=5)
    for obs in list(observations_from_trial(toy_trial()))[:15]:
        monitor.step(obs)
    assert "toy_stalling" in monitor.degraded and "still not returned" in monitor.degraded["toy_stalling"]


def test_non_finite_times_are_rejected_and_backward_time_is_stale() -> None:
    task = toy_task()
    monitor = Monitor(task, [fitted_weight(task)])
    observations = list(observations_from_trial(toy_trial()))
    observations[5].time = math.nan
    observations[6].time = math.inf
    observations[30].time = observations[29].time - 0.05
    verdicts = [monitor.step(obs) for obs in observations]
    assert verdicts[5].level == Level.STALE and math.isnan(verdicts[5].fused) and not verdicts[5].scores
    assert verdicts[30].level == Level.STALE and "clock" in verdicts[30].stale_inputs
    report = monitor.finish()
    assert report.health.rejected_observations == 2 and report.health.frames == 78
    assert any("2 observations rejected" in w for w in report.health.warnings)
    assert report.verdict == "nominal"


def test_an_action_nobody_scored_is_unmonitored_and_so_is_the_trial() -> None:
    task = toy_task()
    report = monitor_trial(task, [SilentDetector(task)], toy_trial())
    assert {a.verdict for a in report.actions} == {UNMONITORED}
    assert all(a.level == Level.STALE for a in report.actions)
    assert report.verdict == UNMONITORED and report.confidence == 0.0
    assert "Not monitored" in report.summary and "4 of 4 actions" in report.summary
    assert report.health.scored_frames == 0


def test_missing_wrench_in_one_action_makes_that_action_unmonitored() -> None:
    task = toy_task()
    monitor = Monitor(task, [fitted_weight(task)])
    for obs in observations_from_trial(toy_trial()):
        if 20 <= obs.index < 30:  # the whole grasp without a wrench reading
            obs.wrench = None
        monitor.step(obs)
    report = monitor.finish()
    verdicts = {a.name: a.verdict for a in report.actions}
    assert verdicts == {"reach": "nominal", "grasp": UNMONITORED, "carry": "nominal", "place": "nominal"}
    assert report.verdict == UNMONITORED and "grasp" in report.summary


def test_a_failure_still_wins_over_an_unmonitored_action() -> None:
    task = toy_task()
    monitor = Monitor(task, [fitted_weight(task)])
    for obs in observations_from_trial(toy_trial(drop_at=45)):
        if obs.index < 20:
            obs.wrench = None
        monitor.step(obs)
    report = monitor.finish()
    assert report.actions[0].verdict == UNMONITORED and report.verdict == "drop"


def test_guard_errors_on_every_tick_give_an_unmonitored_report_and_can_fail_the_tree() -> None:
    task = toy_task()
    monitor = Monitor(task, [fitted_weight(task)])

    def broken() -> Observation:
        raise OSError("camera driver gone")

    guard = MonitorGuard(monitor, broken, nominal=Status.SUCCESS)
    tree = py_trees.composites.Sequence("seq", memory=False, children=[guard])
    for _ in range(12):
        tree.tick_once()
    assert tree.status == Status.SUCCESS and guard.errors == 12  # the tree is never broken by the monitor
    report = monitor.finish()
    assert report.verdict == UNMONITORED and report.health.monitor_errors == 12
    assert report.health.frames == 0 and "12 monitoring errors" in report.summary

    strict = MonitorGuard(Monitor(task, [fitted_weight(task)]), broken, fail_after_errors=3)
    statuses = [strict.tick_once() or strict.status for _ in range(3)]
    assert statuses[:2] == [Status.RUNNING, Status.RUNNING] and statuses[2] == Status.FAILURE
    assert "unmonitored: 3 monitoring errors in a row" in strict.feedback_message


def test_objects_the_regions_name_but_the_trial_lacks_are_reported_once() -> None:
    task = toy_task(actions=[
        {"id": 0, "name": "reach", "duration": {"max": 4.0},
         "rois": [{"name": "cup", "objects": ["cup"]}, {"name": "hand", "objects": ["gripper_tip", "cup"]}]},
        {"id": 1, "name": "grasp", "duration": {"max": 2.0}},
        {"id": 2, "name": "carry", "duration": {"max": 6.0}},
        {"id": 3, "name": "place", "duration": {"max": 4.0}},
    ])
    observations = list(observations_from_trial(toy_trial()))
    for obs in observations:
        obs.object_boxes = {"cup": [0, 0, 5, 5]}
    monitor = Monitor(task, [fitted_weight(task)])
    for obs in observations:
        monitor.step(obs)
    warnings = monitor.finish().health.warnings
    about = [w for w in warnings if "gripper_tip" in w]
    assert len(about) == 1 and "reach.hand" in about[0] and not any("'cup'" in w for w in warnings)
    bare = monitor_trial(task, [fitted_weight(task)], toy_trial())
    assert any("no object boxes" in w for w in bare.health.warnings)
