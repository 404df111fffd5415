"""The streaming monitor: verdicts per action, isolation of bad plugins, stale inputs, NaN, bounded memory."""

from __future__ import annotations

import json
import math
import tracemalloc

import numpy as np
import pytest
from toy_monitoring import (
    ConstantDetector,
    FakeClock,
    RaisingDetector,
    SlowDetector,
    fitted_weight,
    toy_task,
    toy_trial,
)

from taskmon.detectors.contract import Calibration, Threshold
from taskmon.monitor.monitor import Monitor
from taskmon.monitor.offline import monitor_trial
from taskmon.observation import Observation, observations_from_trial
from taskmon.report.model import Report
from taskmon.tracking.timeline import TimelineTracker


def test_nominal_trial_is_nominal_in_every_action():
    task = toy_task()
    report = monitor_trial(task, [fitted_weight(task)], toy_trial("test", seed=11))
    assert [a.name for a in report.actions] == ["reach", "grasp", "carry", "place"]
    assert report.verdict == "nominal"
    assert all(a.verdict == "nominal" for a in report.actions)
    assert report.actions[2].start == pytest.approx(3.0) and report.actions[2].end == pytest.approx(5.9)
    assert report.health.frames == 80 and not report.health.degraded
    assert report.ground_truth is not None and report.ground_truth.outcome == 0


def test_drop_is_found_in_carry_with_onset_evidence_and_recovery():
    task = toy_task()
    report = monitor_trial(task, [fitted_weight(task)], toy_trial("drop", seed=12, drop_at=45))
    carry = report.actions[2]
    assert carry.verdict == "drop"
    assert carry.onset == pytest.approx(4.5)
    assert carry.onset_frame == 45
    assert carry.contributing == ["weight"]
    assert "pick the book up again" in carry.explanation and carry.recovery == "pick the book up again"
    assert "wrench.fz" in carry.explanation
    assert report.verdict == "drop" and report.failed_action == "carry" and report.onset == pytest.approx(4.5)
    assert 45 in carry.key_frames
    assert [a.verdict for a in report.actions[:2]] == ["nominal", "nominal"]


def test_streaming_frame_verdicts_switch_to_failure_at_the_onset():
    task = toy_task()
    monitor = Monitor(task, [fitted_weight(task)], trial_name="drop")
    verdicts = [monitor.step(obs) for obs in observations_from_trial(toy_trial("drop", seed=12, drop_at=45))]
    assert [v.verdict for v in verdicts[:45]] == ["nominal"] * 45
    assert verdicts[45].verdict == "drop" and verdicts[45].level == "error" and verdicts[45].onset == 4.5
    assert "Recovery" in verdicts[45].explanation
    assert verdicts[60].action.name == "place" and verdicts[60].verdict == "nominal"  # a new action starts clean
    assert monitor.finish().actions[2].verdict == "drop"


def test_min_duration_delays_confirmation_but_keeps_the_onset():
    task = toy_task(fusion={"strategy": "max", "min_duration_s": 0.5})
    monitor = Monitor(task, [fitted_weight(task)])
    verdicts = [monitor.step(obs) for obs in observations_from_trial(toy_trial("drop", seed=12, drop_at=45))]
    assert verdicts[49].verdict == "nominal" and verdicts[49].level == "warn"
    assert verdicts[50].verdict == "drop"
    assert monitor.finish().actions[2].onset == pytest.approx(4.5)


def test_raising_detector_is_isolated_and_the_monitor_goes_on():
    task = toy_task()
    raising = RaisingDetector(task, {"fail_at": 25}, instance_name="raising")
    report = monitor_trial(task, [fitted_weight(task), raising], toy_trial("drop", seed=12, drop_at=45))
    assert raising.calls == 26  # never called again after the first exception
    assert "raising" in report.health.degraded and "ValueError: boom" in report.health.degraded["raising"]
    assert "frame 25" in report.health.degraded["raising"]
    assert report.actions[2].verdict == "drop"  # the other detector still decides
    by_action = {a.name: {d.detector: d for d in a.detectors} for a in report.actions}
    assert not by_action["reach"]["raising"].degraded
    assert by_action["grasp"]["raising"].degraded and by_action["place"]["raising"].degraded
    assert any(e.detector == "raising" and e.degraded for e in report.trial_evidence)


def test_slow_detector_is_isolated_after_consecutive_slow_frames_only():
    task = toy_task()
    clock = FakeClock()
    # slow on 5 scattered frames, then on every frame from 40 on
    slow = SlowDetector(task, {"clock": clock, "ms": 50, "slow": set(range(10, 60, 10)) | set(range(40, 80))},
                        instance_name="slow")
    monitor = Monitor(task, [slow], max_detector_ms=20, slow_frames=4, warmup_frames=0, timer=clock)
    verdicts = [monitor.step(obs) for obs in observations_from_trial(toy_trial())]
    report = monitor.finish()
    assert "slow" in report.health.degraded and "too slow" in report.health.degraded["slow"]
    assert slow.calls == 44  # isolated on frame 43, the 4th consecutive slow frame
    assert "slow" not in verdicts[42].degraded and "slow" in verdicts[43].degraded
    assert report.timings.detectors_ms["slow"] == pytest.approx(7 * 50 / 44, abs=1e-3)  # frames 10, 20, 30, 40-43


def test_missing_and_late_inputs_make_frames_stale():
    task = toy_task()
    monitor = Monitor(task, [fitted_weight(task)], stale_after_s=0.3)
    observations = list(observations_from_trial(toy_trial()))
    observations[10].wrench = None
    observations[20].sensor_times["wrench"] = observations[20].time - 1.0
    levels = [monitor.step(obs).level for obs in observations]
    assert levels[10] == "stale" and levels[20] == "stale"
    assert levels.count("stale") == 2
    report = monitor.finish()
    assert report.health.stale_frames == 2
    assert any("wrench: missing" in w for w in report.health.warnings)
    assert any("older than 0.3 s" in w for w in report.health.warnings)


def test_nan_readings_are_counted_per_stream_and_not_scored():
    task = toy_task()
    report = monitor_trial(task, [fitted_weight(task)], toy_trial(nan_frames=[3, 4, 50]))
    assert report.health.nan_readings == {"wrench": 3}
    assert report.health.stale_frames == 3
    assert report.scores.detectors["weight"][3] is None
    assert report.verdict == "nominal"


def test_action_end_verdicts_fail_the_action_with_the_detectors_hint():
    task = toy_task()
    clip = ConstantDetector(task, {"value": 0.0, "at_end": ["place"], "mode": "collision"}, instance_name="clip")
    clip.calibration = Calibration(Threshold(1.0, 1.0))
    report = monitor_trial(task, [clip], toy_trial())
    place = report.actions[3]
    assert place.verdict == "collision" and place.onset == pytest.approx(7.9)
    assert [a.verdict for a in report.actions[:3]] == ["nominal"] * 3


def test_hint_outside_the_action_falls_back_to_signatures():
    task = toy_task(detectors=[{"type": "toy_constant", "name": "bump"}])
    bump = ConstantDetector(task, {"value": 3.0, "mode": "drop"}, instance_name="bump")
    bump.calibration = Calibration(Threshold(1.0, 1.0))
    report = monitor_trial(task, [bump], toy_trial())
    verdicts = {a.name: a.verdict for a in report.actions}
    # drop is not possible while placing: the 'bump' signature names collision
    assert verdicts["place"] == "collision"
    assert verdicts["carry"] == "drop"  # the hint names a mode allowed in carry
    assert verdicts["reach"] == "unknown_failure"  # no failure mode is possible in reach


def test_report_round_trips_through_json_and_validates():
    task = toy_task()
    report = monitor_trial(task, [fitted_weight(task)], toy_trial("drop", seed=12, drop_at=45))
    data = json.loads(report.model_dump_json())
    again = Report.model_validate(data)
    assert again.actions[2].verdict == "drop"
    assert len(again.scores.times) == 80 and again.scores.levels[45] == "error"


def test_predicted_timelines_are_marked_in_the_report():
    task = toy_task()
    trial = toy_trial()
    trial.actions_predicted = True
    trial.action_confidence = np.linspace(0.5, 1.0, trial.n_frames)
    report = monitor_trial(task, [fitted_weight(task)], trial)
    assert all(a.predicted is not None for a in report.actions)
    assert report.actions[0].predicted.confidence == pytest.approx(float(np.mean(trial.action_confidence[:20])),
                                                                   abs=1e-3)


class ListTracker:
    """An injected tracker (as a behaviour tree would be): the action comes from outside the observations."""

    def __init__(self, task, ids):
        self.inner = TimelineTracker(task)
        self.ids = ids

    def update(self, observation):
        observation = Observation(time=observation.time, index=observation.index, action_id=self.ids[observation.index])
        return self.inner.update(observation)


def test_injected_tracker_decides_the_actions():
    task = toy_task()
    ids = [0] * 40 + [3] * 40
    report = monitor_trial(task, [fitted_weight(task)], toy_trial(), tracker=ListTracker(task, ids))
    assert [a.name for a in report.actions] == ["reach", "place"]


def test_memory_stays_bounded_over_a_long_stream():
    task = toy_task()
    detector = fitted_weight(task)
    trial = toy_trial(repeat=1)
    template = list(observations_from_trial(trial))

    def run(frames: int) -> int:
        monitor = Monitor(task, [detector], history_frames=1000, max_actions=50)
        tracemalloc.start()
        for i in range(frames):
            base = template[i % len(template)]
            monitor.step(Observation(time=i * 0.1, index=i, wrench=base.wrench, gripper=base.gripper,
                                     action_id=base.action_id, sensor_times={"wrench": i * 0.1}))
        current, _ = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        report = monitor.finish()
        assert len(report.scores.times) <= 1000
        return current, report

    small, report_small = run(4000)
    large, report_large = run(20000)
    # 5 times more frames, (nearly) the same retained memory: the timeline and action list are capped
    assert large < small + 100_000, (small, large)
    assert len(report_large.actions) == 50
    assert any("dropped to bound memory" in w for w in report_large.health.warnings)
    assert report_large.scores.frames_per_sample > report_small.scores.frames_per_sample
    # a decimated timeline keeps the peaks: the maximum fused score survives the merging
    assert max(v for v in report_large.scores.fused if v is not None) == pytest.approx(
        max(v for v in report_small.scores.fused if v is not None), rel=0.2)
    assert not math.isnan(report_large.confidence)


@pytest.mark.parametrize(("failure", "seed", "action"), [
    ("book_dropped", 1, "approach"), ("book_dropped", 2, "approach"),
    ("books_disturbed", 1, "place"), (None, 2, None)])
def test_expectations_through_the_monitor_find_simulated_failures_at_their_onset(failure, seed, action):
    simulator = pytest.importorskip("taskmon.simulator")
    from taskmon.detectors.discovery import build_detectors
    from taskmon.task import load_task

    task = load_task("bookshelf_place")
    trial = simulator.simulate_trial(task, seed, failure=failure, size=(32, 24), keep_frames=False)
    report = monitor_trial(task, build_detectors(task), trial)
    assert report.verdict == (failure or "nominal")
    assert report.failed_action == action
    if failure is not None:
        start, _ = trial.labels.anomalies[0]
        assert trial.frame_times[start] <= report.onset <= trial.frame_times[start] + 0.2
        failed = next(a for a in report.actions if a.name == action)
        assert failed.contributing == ["expectations"] and failed.recovery


def test_the_streaming_example_in_docs_runs(capsys):
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "monitor.md").read_text()
    code = re.findall(r"```python\n(.*?)```", text, re.S)[0]
    exec(compile(code, "docs/monitor.md", "exec"), {})
    assert "drop carry 1.5" in capsys.readouterr().out


def test_evidence_keeps_one_sentence_per_violated_expectation():
    from taskmon.detectors.contract import DetectorScore
    from taskmon.monitor.action_summary import DetectorTally

    def score(*names):
        items = [{"expectation": n, "sentence": f"{n} violated"} for n in names]
        return DetectorScore("expectations", 2.0, 2.0, 1.0, True, evidence="; ".join(i["sentence"] for i in items),
                             details={"violations": list(names), "items": items})

    tally = DetectorTally("expectations", "expectations")
    for i, names in enumerate([("force",), ("force",), ("force", "gripper"), ("gripper",)]):
        tally.add(i * 0.1, i, score(*names))
    assert tally.evidence == ["force violated", "gripper violated"]
    assert tally.expectations == ["force", "gripper"] and tally.first_alarm == 0.0


def test_unnumbered_observations_are_counted_and_backward_time_is_reported():
    task = toy_task()
    monitor = Monitor(task, [fitted_weight(task)])
    observations = list(observations_from_trial(toy_trial()))
    for obs in observations:
        obs.index = 0  # a live source that does not number its observations
    observations[30].time = observations[29].time - 0.05
    verdicts = [monitor.step(obs) for obs in observations]
    assert [v.index for v in verdicts] == list(range(80))
    report = monitor.finish()
    assert [a.start_frame for a in report.actions] == [0, 20, 30, 60]
    assert any("went backwards 1 times" in w for w in report.health.warnings)
