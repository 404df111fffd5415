"""Predicate chain: nominal runs pass; an unseen predicate transition is flagged and named."""

from __future__ import annotations

import numpy as np
import pytest
from taskmon_plugins.hmm.predicate_chain import PredicateChainDetector, task_predicates

from taskmon.detectors.contract import replay
from taskmon.task.model import TaskModel
from taskmon.trial.trial import GRIPPER, WRENCH, Stream, Trial

FPS = 20.0


def make_task() -> TaskModel:
    return TaskModel.model_validate({
        "schema_version": 1,
        "task": "toy_carry",
        "robot": {"name": "toy", "urdf": "bundled:mobile_manipulator"},
        "modalities": ["wrench", "gripper"],
        "actions": [
            {"id": 1, "name": "grasp", "expectations": [
                {"name": "gripper_closed", "signal": "gripper", "above": 0.25, "when": "at_end"}]},
            {"id": 2, "name": "carry", "expectations": [
                {"name": "holding", "signal": "gripper", "above": 0.25},
                {"name": "weight_felt", "signal": "wrench.fz", "above": 3.0, "tare": True}]},
            {"id": 3, "name": "place", "expectations": [
                {"name": "weight_gone", "signal": "wrench.fz", "below": 3.0, "tare": True, "when": "at_end"}]},
        ],
    })


def make_trial(rng: np.random.Generator, name: str, drop_at: float | None = None, bias: float = 0.0) -> Trial:
    lengths = [int(rng.integers(38, 43)) for _ in range(3)]
    actions = np.concatenate([np.full(n, a) for a, n in zip((1, 2, 3), lengths)])
    m = len(actions)
    times = np.arange(m) / FPS
    grasp_end = lengths[0]
    gripper = np.full(m, -0.5)
    gripper[grasp_end // 2: grasp_end + lengths[1] + lengths[2] // 2] = 0.5
    fz = np.zeros(m)
    fz[grasp_end: grasp_end + lengths[1] + lengths[2] // 3] = 8.0  # weight from carry start to a third of place
    if drop_at is not None:
        fz[grasp_end + int(drop_at * lengths[1]): grasp_end + lengths[1]] = 0.0
    wrench = np.zeros((m, 6))
    wrench[:, 2] = fz + bias + rng.normal(0, 0.3, m)
    return Trial(name=name, frame_times=times, actions=actions,
                 streams={WRENCH: Stream(times, wrench), GRIPPER: Stream(times, gripper)})


def alarms(detector: PredicateChainDetector, trial: Trial) -> list[tuple[int, str]]:
    out = []
    for action_id, raw in replay(detector, trial):
        scored = detector.calibrated(raw, action_id)
        if scored is not None and scored.alarm and (action_id, scored.evidence) not in out:
            out.append((action_id, scored.evidence))
    return out


@pytest.fixture(scope="module")
def fitted() -> PredicateChainDetector:
    rng = np.random.default_rng(3)
    trials = [make_trial(rng, f"n{i}") for i in range(12)]
    detector = PredicateChainDetector(make_task())
    detector.fit(trials)
    detector.calibrate(trials)
    return detector


def test_predicates_come_from_the_expectations() -> None:
    # 'holding' has the signal and bound of 'gripper_closed': one predicate, grounded once
    names = [p.name for p in task_predicates(make_task(), None)]
    assert names == ["gripper_closed", "weight_felt", "weight_gone"]
    detector = PredicateChainDetector(make_task())
    assert detector.action_predicates == {1: [0], 2: [0, 1], 3: [2]}
    assert detector._names[2] == ["holding", "weight_felt"]  # each action names it its own way
    assert detector.needed_modalities() == ("wrench", "gripper")  # not tactile: the monitor would skip it without


def test_nominal_runs_and_a_biased_sensor_pass(fitted: PredicateChainDetector) -> None:
    rng = np.random.default_rng(50)
    for i in range(5):
        assert alarms(fitted, make_trial(rng, f"held{i}")) == []
    assert alarms(fitted, make_trial(rng, "bias", bias=17.0)) == []  # tared


def test_an_unseen_transition_is_flagged_naming_the_predicates(fitted: PredicateChainDetector) -> None:
    found = alarms(fitted, make_trial(np.random.default_rng(9), "drop", drop_at=0.5))
    assert found, "a drop during carry must be flagged"
    action_id, evidence = found[0]
    assert action_id == 2
    assert "during carry" in evidence and "weight_felt became false" in evidence and "never seen" in evidence


def test_round_trip(fitted: PredicateChainDetector, tmp_path) -> None:
    fitted.save(tmp_path / "pc")
    loaded = PredicateChainDetector.load(tmp_path / "pc", fitted.task)
    trial = make_trial(np.random.default_rng(9), "drop", drop_at=0.5)
    assert alarms(loaded, trial) == alarms(fitted, trial)
