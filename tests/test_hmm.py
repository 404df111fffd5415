"""HMM detector: forward recursion vs hmmlearn, fit/calibrate/save/load, nominal vs perturbed trials."""

from __future__ import annotations

import numpy as np
import pytest
from hmmlearn.hmm import GaussianHMM
from taskmon_plugins.hmm.detector import HMMDetector
from taskmon_plugins.hmm.fitting import fit_with_bic
from taskmon_plugins.hmm.forward import GaussianHMMParams, OnlineForward, prefix_logliks

from taskmon.detectors.contract import Detector, replay
from taskmon.detectors.discovery import detector_class
from taskmon.task.model import TaskModel
from taskmon.trial.trial import GRIPPER, JOINT_VELOCITIES, WRENCH, Stream, Trial

FPS = 20.0


def make_task(detector_config: dict | None = None) -> TaskModel:
    return TaskModel.model_validate({
        "schema_version": 1,
        "task": "toy_pick",
        "robot": {"name": "toy", "urdf": "bundled:mobile_manipulator"},
        "modalities": ["wrench", "gripper", "joints"],
        "actions": [{"id": 1, "name": "reach"}, {"id": 2, "name": "carry"}, {"id": 3, "name": "place"}],
        "detectors": [{"type": "hmm", "config": detector_config or {}}],
    })


def make_trial(rng: np.random.Generator, name: str, bias: float = 0.0,
               impact: tuple[int, float] | None = None, stall: int = 0) -> Trial:
    """Three actions with their own wrench, gripper and joint-velocity course; optional impact (action, N).

    ``stall`` frames are appended to carry with the signals of its end (the robot stops moving).
    """
    lengths = [int(rng.integers(55, 66)), int(rng.integers(55, 66)), int(rng.integers(55, 66))]
    actions = np.concatenate([np.full(n, a) for a, n in zip((1, 2, 3), lengths)])
    m = len(actions)
    times = np.arange(m) / FPS
    wrench = rng.normal(0.0, 0.4, (m, 6))
    wrench[:, 3:] *= 0.1
    wrench[actions == 2, 2] += 8.0  # the object's weight while carrying
    wrench[:, 2] += bias
    gripper = np.where(actions == 1, -0.5, 0.5)
    phase = np.concatenate([np.linspace(0, np.pi, n) for n in lengths])
    jv = np.column_stack([0.3 * np.sin(phase) * (actions != 2), 0.2 * np.sin(phase) * (actions == 2),
                          np.zeros(m)]) + rng.normal(0, 0.01, (m, 3))
    if stall:
        end = lengths[0] + lengths[1] - 1
        keep = np.concatenate([np.arange(end + 1), np.full(stall, end), np.arange(end + 1, m)])
        actions, wrench, gripper, jv = actions[keep], wrench[keep], gripper[keep], jv[keep]
        wrench[end + 1: end + 1 + stall] += rng.normal(0.0, 0.4, (stall, 6)) * np.r_[1, 1, 1, 0.1, 0.1, 0.1]
        m = len(actions)
        times = np.arange(m) / FPS
    if impact is not None:
        action, force = impact
        frames = np.flatnonzero(actions == action)
        hit = frames[len(frames) // 2: len(frames) // 2 + 6]
        wrench[hit, 0] += force
        wrench[hit, 4] += force / 10
    return Trial(name=name, frame_times=times, actions=actions, joint_names=("a", "b", "c"),
                 streams={WRENCH: Stream(times, wrench), GRIPPER: Stream(times, gripper),
                          JOINT_VELOCITIES: Stream(times, jv)})


def max_per_action(detector: Detector, trial: Trial) -> dict[int, float]:
    out: dict[int, float] = {}
    for action_id, raw in replay(detector, trial):
        scored = detector.calibrated(raw, action_id)
        if scored is not None and action_id is not None:
            out[action_id] = max(out.get(action_id, -np.inf), scored.normalised)
    return out


@pytest.fixture(scope="module")
def fitted() -> tuple[HMMDetector, list[Trial]]:
    rng = np.random.default_rng(7)
    trials = [make_trial(rng, f"n{i}") for i in range(10)]
    detector = HMMDetector(make_task(), {"n_states": 3, "n_iter": 15, "cv_folds": 3})
    detector.fit(trials)
    detector.calibrate(trials, 0.01)
    return detector, trials


def test_forward_recursion_equals_hmmlearn_score_on_every_prefix() -> None:
    rng = np.random.default_rng(0)
    model = GaussianHMM(n_components=4, covariance_type="diag", random_state=0, n_iter=5)
    x = np.concatenate([rng.normal(m, 1.0, (40, 3)) for m in (0.0, 3.0, -2.0)])
    model.fit(x)
    params = GaussianHMMParams.from_hmmlearn(model)
    forward = OnlineForward(params)
    increments, _ = prefix_logliks(params, x)
    for t in range(len(x)):
        forward.step(x[t])
        if t % 7 == 0 or t == len(x) - 1:
            expected = model.score(x[: t + 1])
            assert forward.loglik == pytest.approx(expected, rel=1e-6, abs=1e-8)
            assert np.sum(increments[: t + 1]) == pytest.approx(expected, rel=1e-6, abs=1e-8)
    # an outlier far from every state must not underflow to -inf
    forward.step(np.full(3, 1e3))
    assert np.isfinite(forward.loglik)


def test_bic_picks_the_number_of_states_the_data_has() -> None:
    rng = np.random.default_rng(1)
    seqs = [np.concatenate([rng.normal(m, 0.3, (50, 2)) for m in (0.0, 4.0, 8.0)]) for _ in range(4)]
    fitted = fit_with_bic(seqs, [1, 3], seed=0, n_iter=20)
    assert fitted.params.n_states == 3
    assert set(fitted.candidates) == {1, 3} and fitted.candidates[3] < fitted.candidates[1]


def test_entry_point_and_fit_info(fitted: tuple[HMMDetector, list[Trial]]) -> None:
    detector, _ = fitted
    assert detector_class("hmm") is HMMDetector
    info = detector.fit_info
    assert info["trials"] == 10 and info["seconds"] > 0 and info["cv_folds"] == 3
    assert "wrench_hp.fx" in info["features"] and "joint_speed" in info["features"]
    assert set(detector.calibration.per_action) == {1, 2, 3}
    assert detector.needed_modalities() == ("wrench", "gripper", "joints") and detector.features == ()
    only_wrench = HMMDetector(make_task(), {"signals": ["wrench_hp"]})
    assert only_wrench.needed_modalities() == ("wrench",)  # a missing gripper reading must not silence it


def test_nominal_trials_pass_and_an_impact_is_flagged_in_its_action(fitted: tuple[HMMDetector, list[Trial]]) -> None:
    detector, _ = fitted
    rng = np.random.default_rng(99)
    for i in range(4):
        scores = max_per_action(detector, make_trial(rng, f"held{i}"))
        assert max(scores.values()) < 1.0, scores
    hit = max_per_action(detector, make_trial(rng, "hit", impact=(2, 12.0)))
    assert hit[2] >= 1.0, hit
    assert hit[1] < 1.0  # the impact is in carry, not before


def test_a_stall_is_caught_by_the_state_occupancy_bounds(fitted: tuple[HMMDetector, list[Trial]]) -> None:
    detector, _ = fitted
    trial = make_trial(np.random.default_rng(21), "stall", stall=200)  # 10 s stuck at the end of carry
    alarms = [s for a, s in replay(detector, trial) if a == 2 and s is not None
              and detector.calibrated(s, a).alarm]
    assert alarms, "staying far longer than any nominal run in one state must alarm"
    stayed = [s for s in alarms if "stayed" in (s.evidence or "")]
    assert stayed and "nominal at most" in stayed[0].evidence
    quiet = HMMDetector(detector.task, {**detector.config, "occupancy": False})
    quiet.load_state_tensors(detector.state_tensors())
    quiet.load_extra_state(detector.extra_state())
    quiet.fitted, quiet.calibration = True, detector.calibration
    assert not any("stayed" in (s.evidence or "") for _, s in replay(quiet, trial) if s is not None)


def test_tare_removes_a_sensor_bias(fitted: tuple[HMMDetector, list[Trial]]) -> None:
    detector, _ = fitted
    rng = np.random.default_rng(5)
    scores = max_per_action(detector, make_trial(rng, "biased", bias=17.0))
    assert max(scores.values()) < 1.0, scores
    untared = HMMDetector(detector.task, {"n_states": 3, "n_iter": 15, "cv_folds": 3, "tare": False,
                                          "signals": ["wrench", "gripper"]})
    train = [make_trial(np.random.default_rng(100 + i), f"n{i}") for i in range(6)]
    untared.fit(train)
    untared.calibrate(train)
    assert max(max_per_action(untared, make_trial(rng, "biased", bias=17.0)).values()) >= 1.0


def test_save_load_round_trip_scores_identically(fitted: tuple[HMMDetector, list[Trial]], tmp_path) -> None:
    detector, _ = fitted
    detector.save(tmp_path / "hmm")
    loaded = HMMDetector.load(tmp_path / "hmm", detector.task)
    assert loaded.fitted and loaded.layout.names == detector.layout.names
    trial = make_trial(np.random.default_rng(3), "probe", impact=(3, 8.0))
    a = [None if s is None else s.value for _, s in replay(detector, trial)]
    b = [None if s is None else s.value for _, s in replay(loaded, trial)]
    assert a == pytest.approx(b, rel=1e-12)
    assert loaded.calibration.per_action[2].threshold == detector.calibration.per_action[2].threshold


def test_online_scores_match_the_offline_values_used_for_statistics(fitted: tuple[HMMDetector, list[Trial]]) -> None:
    """Calibration statistics come from the vectorised path; the monitor uses the online one: they must agree."""
    from taskmon_plugins.hmm.detector import TrialSequence

    detector, trials = fitted
    trial = trials[0]
    online = np.array([s.details["loglik"] for _, s in replay(detector, trial) if s is not None])
    z = detector.normaliser(detector._raw_features(trial))
    seq = TrialSequence(trial.name, z, trial.actions.astype(int), trial.frame_times)
    offline = np.full(trial.n_frames, np.nan)
    for key, model in detector.models.items():
        segments = [(s, e) for a, s, e in seq.segments() if a == key]
        values = detector._sequence_values(model.params, seq, key, model.stats)
        for (s, e), (_, v, _) in zip(segments, values):
            offline[s:e + 1] = v
    assert online == pytest.approx(offline, abs=1e-3)  # details are rounded to 4 decimals


def test_per_task_mode_and_state_bins_and_fixed_threshold() -> None:
    rng = np.random.default_rng(11)
    trials = [make_trial(rng, f"n{i}") for i in range(6)]
    detector = HMMDetector(make_task(), {"mode": "per_task", "n_states": 6, "n_iter": 10, "cv_folds": 2,
                                         "progress_by": "states", "threshold": "fixed", "fixed_threshold": 6.0})
    detector.fit(trials)
    calibration = detector.calibrate(trials)
    assert calibration.default.threshold == 6.0 and not calibration.per_action
    assert list(detector.models) == [-1]
    hit = max_per_action(detector, make_trial(rng, "hit", impact=(2, 15.0)))
    assert hit[2] >= 1.0


def test_bad_config_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="mode"):
        HMMDetector(make_task(), {"mode": "both"})
    from taskmon.errors import TaskmonError

    detector = HMMDetector(make_task(), {"signals": ["smell"]})
    with pytest.raises(TaskmonError, match="smell"):
        detector.fit([make_trial(np.random.default_rng(0), "x")])


def test_fitting_on_fewer_nominal_trials_than_it_needs_warns_and_names_the_detector() -> None:
    from taskmon.pipeline.fit import FitData, fit_detectors

    rng = np.random.default_rng(11)
    config = {"n_states": 3, "n_iter": 10, "cv_folds": 2}

    def fit_on(n: int) -> list[str]:
        trials = [make_trial(rng, f"n{i}") for i in range(n)]
        detector = HMMDetector(make_task(config), config)
        detector.expected_durations = {1: 2.0, 2: 2.0, 3: 2.0}
        warnings: list[str] = []
        fit_detectors(make_task(config), [detector], FitData(trials, trials, trials), 0.01, progress=False,
                      warnings=warnings)
        return [w for w in warnings if "recommended" in w]

    assert fit_on(2) == ["hmm learns from 2 nominal trials; 3 or more are recommended, fewer make it flag "
                         "ordinary variation"]
    assert fit_on(3) == []
