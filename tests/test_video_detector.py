"""The video classifier detector: training, verdicts offline and in the monitor's loop, persistence."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from taskmon_plugins.video.detector import VideoClassifierDetector
from taskmon_plugins.video.models import (
    VARIANTS,
    ClipClassifier,
    SensorBranch,
    read_weights,
    torchvision_backbone,
)
from taskmon_plugins.video.outcomes import OutcomeSpace, outcome_at
from taskmon_plugins.video.toy import toy_dataset, toy_task, toy_trial

from taskmon.detectors.frames import replay_trial
from taskmon.errors import ModelFileError, PluginError
from taskmon.metrics.classification import binary_metrics, classification_report, multiclass_metrics
from taskmon.observation import ActionState

TINY = {"n_frames": 8, "size": 24, "width": 4, "epochs": 2, "batch_size": 4, "progress": False, "threads": 1,
        "patience": 5}


@pytest.fixture(scope="module")
def task():
    return toy_task()


@pytest.fixture(scope="module")
def trials():
    return toy_dataset(10, seed=3)


@pytest.fixture(scope="module")
def fitted(task, trials):
    detector = VideoClassifierDetector(task, TINY)
    detector.fit(trials)
    return detector


def test_fit_is_seeded_and_reports_training(task, trials, fitted):
    again = VideoClassifierDetector(task, TINY)
    again.fit(trials)
    a, b = fitted.state_tensors(), again.state_tensors()
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    result = fitted.train_result
    assert result is not None and len(result.train_loss) == 2 and len(result.val_loss) == 2
    assert all(np.isfinite(result.train_loss))


def test_trial_verdict_uses_test_time_clips_and_names_a_failure_mode(fitted, trials):
    verdict = fitted.predict_trial(trials[0])
    assert verdict is not None
    long_enough = sum(int(np.sum(trials[0].actions == a)) >= 10 for a in (2, 3, 4))
    assert len(verdict.indices) == 1 + long_enough  # plain clip + one per long-enough relevant action (vfr)
    assert 0.0 <= verdict.value <= 1.0
    assert verdict.failure_mode in ("deconstruction", "open")
    assert verdict.probabilities.shape == (2,)  # multi-label: one output per failure mode


def test_save_load_round_trip_gives_identical_verdicts(fitted, task, trials, tmp_path):
    fitted.calibrate([t for t in trials if t.labels.outcome == 0], 0.01)
    fitted.save(tmp_path / "video")
    loaded = VideoClassifierDetector.load(tmp_path / "video", task)
    meta = json.loads((tmp_path / "video" / "detector.json").read_text())
    assert meta["state"]["outputs"] == ["deconstruction", "open"]
    for trial in trials[:3]:
        a, b = fitted.predict_trial(trial), loaded.predict_trial(trial)
        np.testing.assert_allclose(a.probabilities, b.probabilities, rtol=1e-5, atol=1e-6)
    assert loaded.calibration is not None and loaded.calibration.default.threshold >= 0.5


def test_untrained_save_load_and_predict_error(task, tmp_path):
    detector = VideoClassifierDetector(task, TINY)
    detector.save(tmp_path / "empty")
    loaded = VideoClassifierDetector.load(tmp_path / "empty", task)
    with pytest.raises(PluginError, match="not trained"):
        loaded.predict_trial(toy_trial(0, np.random.default_rng(0)))


def run_monitor_loop(detector: VideoClassifierDetector, trial) -> tuple[list, object]:
    """Drive the detector as the monitor does: score every frame, action_ended on changes, trial_ended."""
    ended, previous, context = [], None, None
    for context in replay_trial(detector.task, trial, on_start=detector.reset):
        obs, state = context.observation, context.action
        if previous is not None and previous.id != state.id:
            done = ActionState(previous.id, previous.name, previous.start_time, obs.time - previous.start_time)
            ended.append((done.name, detector.action_ended(done, context)))
        assert detector.score_frame(context) is None  # no per-frame opinion
        previous = state
    done = ActionState(previous.id, previous.name, previous.start_time, previous.elapsed)
    ended.append((done.name, detector.action_ended(done, context)))
    return ended, detector.trial_ended(context)


def test_monitor_loop_matches_offline_verdict_and_writes_contact_sheets(fitted, trials, tmp_path):
    fitted.artifacts_dir = tmp_path / "artifacts"
    try:
        trial = trials[1]
        ended, final = run_monitor_loop(fitted, trial)
    finally:
        fitted.artifacts_dir = None
    verdicts = {name: score for name, score in ended if score is not None}
    assert list(verdicts) == ["Place"]  # the last relevant action completes the clip
    offline = fitted.predict_trial(trial)
    assert final is not None
    assert final.value == pytest.approx(offline.value, abs=1e-5)
    assert final.failure_mode == offline.failure_mode
    assert final.details["frames"][0] == offline.indices[0].tolist()
    kinds = {a["kind"] for a in final.details["artifacts"]}
    assert kinds == {"classifier_frames", "classifier_crops"}
    for artifact in final.details["artifacts"]:
        data = open(artifact["path"], "rb").read()
        assert data[:2] == b"\xff\xd8"  # JPEG
    assert "video classifier" in final.evidence


def test_single_action_labels_follow_the_failure_onset(task):
    detector = VideoClassifierDetector(task, {**TINY, "sampling": "single_action"})
    rng = np.random.default_rng(5)
    opened = toy_trial(2, rng)  # opens during Place
    split = toy_trial(1, rng)  # comes apart during MoveDestination
    prepared = [detector.prepare(opened), detector.prepare(split)]
    examples = detector.examples_of(prepared, [opened, split])
    by_trial = {0: [], 1: []}
    for e in examples:
        action = int(opened.actions[e.segment[0]] if e.trial == 0 else split.actions[e.segment[0]])
        by_trial[e.trial].append((action, e.target.tolist()))
    assert by_trial[0] == [(2, [0.0, 0.0]), (3, [0.0, 0.0]), (4, [0.0, 1.0])]
    assert by_trial[1] == [(2, [1.0, 0.0]), (3, [1.0, 0.0]), (4, [1.0, 0.0])]
    assert outcome_at(2, None, 0) == 2 and outcome_at(0, 5, 10) == 0 and outcome_at(1, 10, 9) == 0


def test_single_action_mode_gives_a_verdict_per_relevant_action_and_aggregates(task, trials):
    detector = VideoClassifierDetector(task, {**TINY, "sampling": "single_action", "epochs": 1})
    detector.fit(trials)
    ended, final = run_monitor_loop(detector, trials[2])
    names = [n for n, s in ended if s is not None]
    assert names == ["MoveDestination", "Wait", "Place"]
    offline = detector.predict_trial(trials[2])
    assert final.value == pytest.approx(offline.value, abs=1e-5)


def test_eq_6_1_aggregation_priority():
    task = toy_task()
    multi = OutcomeSpace.of_task(task, "multiclass", ["deconstruction", "open"])
    nominal, decon, opened = np.array([0.8, 0.1, 0.1]), np.array([0.2, 0.7, 0.1]), np.array([0.1, 0.1, 0.8])
    assert multi.verdict(multi.aggregate([nominal, nominal])) is None
    assert multi.verdict(multi.aggregate([nominal, opened, decon])) == "deconstruction"
    assert multi.verdict(multi.aggregate([opened, nominal])) == "open"
    reverse = OutcomeSpace.of_task(task, "multiclass", ["open"])
    assert reverse.verdict(reverse.aggregate([decon, opened])) == "open"
    labels = OutcomeSpace.of_task(task, "multilabel")
    agg = labels.aggregate([np.array([0.9, 0.1]), np.array([0.2, 0.6])])
    assert agg.tolist() == [0.9, 0.6] and labels.verdict(agg) == "deconstruction"
    assert multi.target(2).tolist() == [0, 0, 1] and multi.target(0).tolist() == [1, 0, 0]
    assert labels.target(1, ["open"]).tolist() == [1, 1]


def test_evaluate_reports_per_class_metrics(fitted, trials):
    metrics = fitted.evaluate(trials[:6])["classification"]
    assert metrics["trials"] == 6
    assert set(metrics["per_class"]) == {"deconstruction", "open"}
    for entry in metrics["per_class"].values():
        assert {"recall", "fpr", "f1", "precision", "support"} <= set(entry)
    assert 0.0 <= metrics["accuracy"] <= 1.0
    assert metrics["outcomes"]["labels"] == ["nominal", "deconstruction", "open"]


def test_classification_metrics_known_values():
    m = binary_metrics(np.array([1, 1, 0, 0, 0], bool), np.array([1, 0, 1, 0, 0], bool))
    assert (m["recall"], m["fpr"], m["precision"], m["f1"]) == (0.5, pytest.approx(1 / 3), 0.5, 0.5)
    assert np.isnan(binary_metrics(np.zeros(3, bool), np.zeros(3, bool))["f1"])
    true = np.array([[1, 0], [0, 1], [0, 0], [1, 1]], bool)
    pred = np.array([[1, 0], [0, 0], [0, 1], [1, 1]], bool)
    report = classification_report(true, pred, ["a", "b"], priority=["b", "a"])
    assert report["per_class"]["a"]["f1"] == 1.0
    assert report["per_class"]["b"]["f1"] == pytest.approx(0.5)
    assert report["f1"] == pytest.approx(0.75)
    assert report["outcomes"]["accuracy"] == pytest.approx(0.5)  # [a, b, nominal, b] vs [a, nominal, b, b]
    assert report["failure"]["recall"] == pytest.approx(2 / 3)
    mc = multiclass_metrics(["x", "y", "y"], ["x", "x", "y"], ["x", "y"])
    assert mc["confusion"] == [[1, 0], [1, 1]] and mc["accuracy"] == pytest.approx(2 / 3)


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_fusion_variants_forward(variant):
    heads = VARIANTS[variant]
    model = ClipClassifier(heads, 3, {"wrench": 6, "gripper": 1}, width=4)
    inputs = {"rgb": torch.zeros(2, 3, 8, 24, 24), "flow": torch.zeros(2, 2, 8, 24, 24),
              "wrench": torch.zeros(2, 6, 8), "gripper": torch.zeros(2, 1, 8)}
    out = model(inputs)
    assert out.shape == (len(heads), 2, 3)


def test_sensor_branch_is_two_dilated_blocks_pooled():
    branch = SensorBranch(6)
    convs = [m for m in branch.modules() if isinstance(m, torch.nn.Conv1d)]
    assert [(c.out_channels, c.kernel_size[0], c.dilation[0]) for c in convs] == [(32, 3, 2), (16, 3, 4)]
    assert branch(torch.zeros(3, 6, 20)).shape == (3, 16)


def test_fused_detector_trains_with_wrench_gripper_and_flow(task, trials):
    detector = VideoClassifierDetector(task, {**TINY, "variant": "I3D-D", "epochs": 1})
    detector.fit(trials[:6])
    verdict = detector.predict_trial(trials[0])
    assert verdict is not None and np.isfinite(verdict.value)
    assert set(detector.sensor_channels) == {"wrench", "gripper"}


def test_config_errors_are_plugin_errors(task):
    with pytest.raises(PluginError, match="sampling"):
        VideoClassifierDetector(task, {"sampling": "everything"})
    with pytest.raises(PluginError, match="variant"):
        VideoClassifierDetector(task, {"variant": "I3D-Z"})
    with pytest.raises(PluginError, match="vfr_counts"):
        VideoClassifierDetector(task, {"vfr_counts": {"Carry": 3}})
    with pytest.raises(PluginError, match="stream"):
        VideoClassifierDetector(task, {"streams": ["rgb", "sonar"]}).fit(toy_dataset(2, seed=0))


def test_torchvision_models_fail_clearly_without_torchvision():
    try:
        import torchvision  # noqa: F401
    except Exception:  # noqa: BLE001
        with pytest.raises(PluginError, match="torchvision"):
            torchvision_backbone("r3d_18")
    else:
        pytest.skip("torchvision is installed here")
    with pytest.raises(PluginError, match="unknown model"):
        torchvision_backbone("resnet9000")


def test_read_weights_safetensors_and_weights_only_torch(tmp_path):
    from safetensors.torch import save_file

    state = {"a.weight": torch.ones(2, 3), "b": torch.zeros(4)}
    save_file(state, str(tmp_path / "w.safetensors"))
    torch.save({"state_dict": state}, tmp_path / "w.pt")
    for name in ("w.safetensors", "w.pt"):
        got = read_weights(tmp_path / name)
        assert set(got) == set(state) and torch.equal(got["a.weight"], state["a.weight"])
    (tmp_path / "bad.pt").write_bytes(b"not a torch file")
    with pytest.raises(ModelFileError, match="cannot read weights"):
        read_weights(tmp_path / "bad.pt")
    with pytest.raises(ModelFileError, match="not found"):
        read_weights(tmp_path / "missing.pt")


def test_taskmon_plugins_lists_the_video_classifier():
    out = subprocess.run([sys.executable, "-m", "taskmon", "plugins", "--json"], capture_output=True, text=True,
                         timeout=120)
    listed = {p["name"]: p for p in json.loads(out.stdout)}
    assert "video_classifier" in listed
    entry = listed["video_classifier"]
    assert entry.get("status", "ok") == "ok" or entry.get("error") in (None, "")
