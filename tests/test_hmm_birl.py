"""The HMM and predicate-chain detectors on the real BIRL Baxter bags (skipped without the fixtures).

Fitted on the eight day-2 nominal trials with the bundled task's configuration: the day-1
collision trial A02 is flagged in the actions where its force-torque transients are, the day-1
nominal trial S02 is not, although its sensor reads +17 N more on z.
"""

from __future__ import annotations

import numpy as np
import pytest

from taskmon.detectors.contract import Detector, replay
from taskmon.detectors.discovery import build_detectors
from taskmon.task import load_task
from taskmon.trial.trial import WRENCH, Stream, Trial

pytestmark = [pytest.mark.real, pytest.mark.slow]


@pytest.fixture(scope="module")
def birl(birl_trials: dict) -> dict[str, list[Trial] | Trial]:
    return birl_trials  # tests/conftest.py


@pytest.fixture(scope="module")
def detectors(birl: dict) -> dict[str, Detector]:
    task = load_task("birl_pick_place")
    built = {d.instance_name: d for d in build_detectors(task) if d.name in ("hmm", "predicate_chain")}
    assert "hmm" in built, "the bundled birl_pick_place task configures the hmm detector"
    for detector in built.values():
        detector.fit(birl["day2"])
        detector.calibrate(birl["day2"], 0.01)
    return built


def flagged(detector: Detector, trial: Trial) -> dict[str, float]:
    """Largest normalised score per action name."""
    names = {a.id: a.name for a in detector.task.actions}
    out: dict[str, float] = {}
    for action_id, raw in replay(detector, trial):
        scored = detector.calibrated(raw, action_id)
        if scored is not None and action_id is not None:
            out[names[action_id]] = max(out.get(names[action_id], -np.inf), scored.normalised)
    return out


def test_collision_trial_is_flagged_where_the_hand_was_hit(birl: dict, detectors: dict) -> None:
    scores = flagged(detectors["hmm"], birl["A02"])
    # torque transients several times the nominal ones while lifting and carrying
    assert scores["lift"] >= 1.5 and scores["carry"] >= 1.5, scores
    assert scores["grasp"] < 1.0, scores


def test_day1_nominal_trial_passes_despite_its_bias(birl: dict, detectors: dict) -> None:
    s02: Trial = birl["S02"]
    assert np.median(s02.per_frame(WRENCH)[:50, 2]) > 10.0  # the bias is really there
    for name, detector in detectors.items():
        scores = flagged(detector, s02)
        assert max(scores.values()) < 1.0, (name, scores)


def test_a_dropped_object_in_real_data_breaks_the_predicate_chain(birl: dict, detectors: dict) -> None:
    """S02 with the object's weight removed from the wrist halfway through carry (a simulated drop)."""
    if "predicate_chain" not in detectors:
        pytest.skip("predicate_chain not configured for birl_pick_place")
    s02: Trial = birl["S02"]
    wrench = s02.streams[WRENCH]
    carry = [(s, e) for a, s, e in s02.action_segments() if a == 3][0]
    place_end = [e for a, s, e in s02.action_segments() if a == 4][0]
    t_drop, t_end = s02.frame_times[(carry[0] + carry[1]) // 2], s02.frame_times[place_end]
    values = wrench.values.copy()
    rest = np.median(values[wrench.times < wrench.times[0] + 0.5, 2])
    in_carry = (wrench.times >= s02.frame_times[carry[0]]) & (wrench.times <= s02.frame_times[carry[1]])
    weight = np.median(values[in_carry, 2]) - rest
    assert 5.0 < weight < 12.0  # the object weighs about 8 N
    values[(wrench.times >= t_drop) & (wrench.times <= t_end), 2] -= weight  # gone from the wrist, noise kept
    dropped = Trial(name="S02_drop", frame_times=s02.frame_times, actions=s02.actions,
                    streams={**s02.streams, WRENCH: Stream(wrench.times, values)}, joint_names=s02.joint_names)
    detector = detectors["predicate_chain"]
    alarms = [(a, s.evidence) for a, s in replay(detector, dropped)
              if s is not None and detector.calibrated(s, a).alarm]
    assert alarms and alarms[0][0] == 3, alarms[:3]
    assert "carry_holding_weight became false" in alarms[0][1]
