"""Action predictors: the core contract, and the MS-TCN predictor on held-out trials."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from taskmon_plugins.segmentation.predictor import SegmentationActionPredictor, graph_decode
from taskmon_plugins.segmentation.synthetic import handover_task, synthetic_handover_dataset

from taskmon.detectors.contract import Detector, FrameContext
from taskmon.errors import ModelFileError, PluginError, TrialError
from taskmon.metrics.segmentation import frame_accuracy
from taskmon.monitor.offline import monitor_trial
from taskmon.tracking.predictor import (
    ActionPredictor,
    fill_missing_timeline,
    fit_action_predictor,
    load_action_predictor,
    predicted_segments,
)

FAST = {"stages": 1, "layers": 8, "channels": 32, "epochs": 30, "lr": 2e-3,
        "modalities": ["flow", "wrench", "gripper"], "flow_size": [64, 48]}


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


class HalfwayPredictor(ActionPredictor):
    """Action 0 for the first half of the trial, then 1; learns the confidence it reports."""

    name = "halfway"

    def fit(self, trials):
        self.confidence = 0.5 + 0.1 * len(trials)

    def predict(self, trial):
        m = trial.n_frames
        return (np.arange(m) >= m // 2).astype(int), np.full(m, getattr(self, "confidence", 0.5))

    def extra_state(self):
        return {"confidence": self.confidence}

    def load_extra_state(self, state):
        self.confidence = state["confidence"]


class SilentDetector(Detector):
    name = "silent"

    def score_frame(self, context: FrameContext):
        return 0.0


def test_fill_missing_timeline_marks_predicted_and_never_overwrites():
    task = handover_task()
    recorded, blank = synthetic_handover_dataset(2, seed=5)
    blank.actions = None
    original = recorded.actions.copy()
    predictor = HalfwayPredictor(task)
    predictor.fit([recorded])
    assert not fill_missing_timeline(recorded, predictor)
    np.testing.assert_array_equal(recorded.actions, original)
    assert fill_missing_timeline(blank, predictor)
    assert blank.actions_predicted and blank.action_confidence.shape == (blank.n_frames,)
    segs = predicted_segments(blank)
    assert [s[0] for s in segs] == [0, 1] and segs[0][3] == pytest.approx(0.6)
    assert predicted_segments(recorded)[0][3] == 1.0


def test_fill_missing_timeline_refuses_bad_predictions():
    task = handover_task()
    trial = synthetic_handover_dataset(1, seed=6)[0]
    trial.actions = None

    class Short(HalfwayPredictor):
        def predict(self, trial):
            return np.zeros(3, int), np.ones(3)

    class Unknown(HalfwayPredictor):
        def predict(self, trial):
            return np.full(trial.n_frames, 42), np.ones(trial.n_frames)

    with pytest.raises(PluginError, match="frames"):
        fill_missing_timeline(trial, Short(task))
    with pytest.raises(PluginError, match=r"\[42\]"):
        fill_missing_timeline(trial, Unknown(task))
    assert trial.actions is None


def test_fit_save_load_through_the_models_entry(tmp_path):
    task = handover_task()
    trials = synthetic_handover_dataset(3, seed=7)
    trials[2].actions = None
    entry = fit_action_predictor(task, trials, "halfway", tmp_path / "action_predictor",
                                 extra={"halfway": HalfwayPredictor})
    assert entry == {"type": "halfway", "dir": "action_predictor", "trials": 2}
    loaded = load_action_predictor(tmp_path, entry, task, extra={"halfway": HalfwayPredictor})
    assert loaded.confidence == pytest.approx(0.7)
    assert load_action_predictor(tmp_path, None, task) is None
    meta = json.loads((tmp_path / "action_predictor" / "predictor.json").read_text())
    (tmp_path / "action_predictor" / "predictor.json").write_text(json.dumps({**meta, "format": "pickle"}))
    with pytest.raises(ModelFileError, match="refusing"):
        load_action_predictor(tmp_path, entry, task, extra={"halfway": HalfwayPredictor})
    with pytest.raises(PluginError, match="no action predictor named"):
        load_action_predictor(tmp_path, {"type": "nope", "dir": "x"}, task)
    for t in trials:
        t.actions = None
    with pytest.raises(TrialError, match="no trial has a recorded action timeline"):
        fit_action_predictor(task, trials, "halfway", tmp_path / "p2", extra={"halfway": HalfwayPredictor})


def test_graph_decode_follows_the_action_order():
    # the network's argmax flickers back to action 0 and skips action 1
    probs = np.array([[0.9, 0.05, 0.05], [0.2, 0.7, 0.1], [0.6, 0.3, 0.1], [0.1, 0.4, 0.5], [0.1, 0.1, 0.8]])
    chain = np.array([[False, True, False], [False, False, True], [False, False, False]])
    start = np.array([True, False, False])
    path = graph_decode(np.log(probs), chain, start)
    assert list(path) == [0, 1, 1, 2, 2]
    assert list(np.argmax(probs, axis=1)) == [0, 1, 0, 2, 2]


def test_segmentation_predictor_labels_held_out_trials(tmp_path):
    task = handover_task()
    train = synthetic_handover_dataset(10, seed=3)
    held_out = synthetic_handover_dataset(6, seed=4)
    predictor = SegmentationActionPredictor(task, FAST)
    predictor.fit(train)
    predictor.save(tmp_path / "p")
    loaded = SegmentationActionPredictor.load(tmp_path / "p", task)
    accuracies = []
    for trial in held_out:
        truth = trial.actions
        trial.actions = None
        assert fill_missing_timeline(trial, loaded)
        accuracies.append(frame_accuracy(trial.actions, truth))
        assert np.all(np.diff(trial.actions) >= 0)  # the handover's actions in their order
    assert np.mean(accuracies) >= 0.9
    # and the monitor runs on a trial that has no recorded timeline, marking the actions predicted
    report = monitor_trial(task, [SilentDetector(task)], held_out[0])
    assert report.actions and all(a.predicted is not None for a in report.actions)
    assert all(0.0 <= a.predicted.confidence <= 1.0 for a in report.actions)


def test_segmentation_predictor_on_simulated_handovers():
    """The simulator's handover_r2h (no video drawn: force-torque, gripper and joints carry the actions)."""
    simulator = pytest.importorskip("taskmon.simulator")
    from taskmon.task.loading import load_task

    task = load_task("handover_r2h")
    kinds = [None, *simulator.simulated_failures(task)]
    rng = np.random.default_rng(8)
    trials = [simulator.simulate_trial(task, rng, kinds[i % len(kinds)], fps=15.0, video=False, name=f"s{i}")
              for i in range(16)]
    config = {**FAST, "modalities": ["wrench", "gripper", "joints"]}
    predictor = SegmentationActionPredictor(task, config)
    predictor.fit(trials[:10])
    accuracies = []
    for trial in trials[10:]:
        truth = trial.actions
        trial.actions = None
        fill_missing_timeline(trial, predictor)
        accuracies.append(frame_accuracy(trial.actions, truth))
    assert np.mean(accuracies) >= 0.9


@pytest.mark.real
def test_segmentation_predictor_on_real_baxter_bags(real_fixtures):
    """Real skill tags of the BIRL Baxter bags: learn from three day-2 trials, label two others."""
    pytest.importorskip("rosbags")
    from taskmon.task.loading import load_task
    from taskmon.trial.bags import import_bag, load_mapping
    from taskmon.trial.trial import Trial

    root = Path(__file__).resolve().parents[1]
    mapping = load_mapping(root / "tasks" / "bag_mappings" / "birl_baxter.yaml")
    task = load_task("birl_pick_place")

    def at_10hz(name: str) -> Trial:
        trial = import_bag(real_fixtures / "birl_baxter_pick_place" / "nominal" / f"{name}.bag", mapping).trial
        times = np.arange(trial.frame_times[0], trial.frame_times[-1], 0.1)
        idx = np.searchsorted(trial.frame_times, times, side="right") - 1
        return Trial(name=name, frame_times=times, streams=trial.streams, joint_names=trial.joint_names,
                     actions=trial.actions[idx], robot=trial.robot)

    train = [at_10hz(f"day2_s0{i}") for i in (1, 2, 3)]
    held_out = [at_10hz(n) for n in ("day2_s06", "day2_s07")]
    predictor = SegmentationActionPredictor(task, {**FAST, "modalities": ["wrench", "gripper", "joints"]})
    predictor.fit(train)
    for trial in held_out:
        truth = trial.actions
        trial.actions = None
        fill_missing_timeline(trial, predictor)
        assert frame_accuracy(trial.actions, truth) >= 0.9, trial.name
        assert [a for a, _, _, _ in predicted_segments(trial)] == [0, 1, 2, 5, 3, 4, 0]
