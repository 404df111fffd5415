"""The MS-TCN segmentation plugin: causality, streaming, loss, features and the detector."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from taskmon_plugins.segmentation.detector import SegmentationDetector
from taskmon_plugins.segmentation.features import FEATURE_VERSION, cached_features, dataset_features
from taskmon_plugins.segmentation.model import SegmentationModel
from taskmon_plugins.segmentation.network import MSTCN, NetworkShape, smoothing_loss
from taskmon_plugins.segmentation.streaming import CausalStream
from taskmon_plugins.segmentation.synthetic import handover_task, synthetic_handover_dataset

from taskmon.detectors.contract import replay
from taskmon.errors import PluginError, TrialError
from taskmon.report.model import Segment
from taskmon.trial.trial import Trial

TINY = {"stages": 2, "layers": 4, "channels": 16, "epochs": 12, "lr": 2e-3, "flow_size": [64, 48],
        "backbone_epochs": 1, "backbone_frames": 300, "batch_size": 4}


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def _network(causal: bool, seed: int = 0) -> MSTCN:
    torch.manual_seed(seed)
    net = MSTCN(NetworkShape(video_dim=5, wrench_dim=6, gripper_dim=1, joints_dim=3, heads={"outcome": 4, "human": 3},
                             stages=2, layers=5, channels=8, causal=causal))
    # non-trivial batch-norm statistics, so that folding them is tested too
    for bn in (net.wrench.bn1, net.wrench.bn2, net.gripper.bn1, net.gripper.bn2, net.joints.bn1, net.joints.bn2):
        bn.running_mean.uniform_(-0.5, 0.5)
        bn.running_var.uniform_(0.5, 2.0)
    return net.eval()


def _inputs(t: int, seed: int) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(1, 5, t, generator=g), torch.randn(1, 6, t, generator=g), torch.randn(1, 1, t, generator=g),
            torch.randn(1, 3, t, generator=g))


@pytest.mark.parametrize("causal", [True, False])
def test_causal_outputs_do_not_see_the_future(causal):
    net = _network(causal)
    video, wrench, gripper, joints = _inputs(60, 1)
    cut = 30
    video2, wrench2, gripper2, joints2 = video.clone(), wrench.clone(), gripper.clone(), joints.clone()
    video2[..., cut + 1:] += 5.0
    wrench2[..., cut + 1:] -= 3.0
    gripper2[..., cut + 1:] = 1.0
    joints2[..., cut + 1:] *= -1.0
    with torch.no_grad():
        a = net(video, wrench, gripper, joints=joints)[-1]
        b = net(video2, wrench2, gripper2, joints=joints2)[-1]
    same = all(torch.allclose(a[h][..., :cut + 1], b[h][..., :cut + 1], atol=1e-6) for h in a)
    assert same == causal  # the offline network does look ahead, the causal one never
    assert not torch.allclose(a["outcome"][..., cut + 1:], b["outcome"][..., cut + 1:])


def test_streaming_equals_the_full_causal_forward():
    net = _network(True)
    video, wrench, gripper, joints = _inputs(80, 2)
    with torch.no_grad():
        full = net(video, wrench, gripper, joints=joints)[-1]
    stream = CausalStream(net)
    for _ in range(2):  # reset really forgets the previous trial
        stream.reset()
        steps = [stream.step(video[0, :, t].numpy(), wrench[0, :, t].numpy(), gripper[0, :, t].numpy(),
                             joints[0, :, t].numpy()) for t in range(80)]
        for head in full:
            expected = torch.softmax(full[head][0], dim=0).T.numpy()
            np.testing.assert_allclose(np.stack([s[head] for s in steps]), expected, atol=1e-5)
    with pytest.raises(ValueError, match="causal"):
        CausalStream(_network(False))


def test_smoothing_loss_is_truncated():
    logits = torch.zeros(1, 2, 3)
    mask = torch.ones(1, 1, 3)
    assert float(smoothing_loss(logits, mask, 4.0)) == 0.0
    jump = torch.tensor([[[0.0, 100.0, 100.0], [0.0, -100.0, -100.0]]])
    # frame 0 -> 1: class 0's log-probability moves by ln 2, class 1's by ~200, which counts as tau^2 = 16;
    # frame 1 -> 2 does not move; the mean is over 2 frame pairs x 2 classes
    assert float(smoothing_loss(jump, mask, 4.0)) == pytest.approx((np.log(2) ** 2 + 16.0) / 4, rel=1e-4)


@pytest.fixture(scope="module")
def handover():
    return handover_task(), synthetic_handover_dataset(8, seed=11)


def test_loss_falls_on_tiny_data(handover):
    task, trials = handover
    model = SegmentationModel(task, {**TINY, "causal": True, "val_fraction": 0.0, "epochs": 60, "batch_size": 2})
    stats = model.fit(trials[:4])
    assert stats["last_loss"] < 0.7 * stats["first_loss"]


def test_variant_a_samples_per_action_and_is_deterministic_at_test_time(handover):
    task, trials = handover
    model = SegmentationModel(task, {**TINY, "variant": "A", "modalities": ["wrench", "gripper"]})
    sample = model.sample(trials[0])
    fixed = model.frame_indices(sample, None)
    assert len(fixed) == 16 * 5
    np.testing.assert_array_equal(fixed, model.frame_indices(sample, None))
    rng = np.random.default_rng(0)
    assert not np.array_equal(model.frame_indices(sample, rng), model.frame_indices(sample, rng))
    with pytest.raises(PluginError, match="causal"):
        SegmentationModel(task, {"variant": "A", "causal": True})


def test_feature_cache_next_to_the_trial(tmp_path):
    trial = Trial(name="t", frame_times=np.arange(5) / 10.0, path=tmp_path)
    calls = []

    def compute():
        calls.append(1)
        return np.arange(10, dtype=np.float32).reshape(5, 2)

    first = cached_features(trial, "k1", compute)
    again = cached_features(trial, "k1", compute)
    assert len(calls) == 1
    np.testing.assert_array_equal(first, again)
    meta = json.loads((tmp_path / "features" / "k1.json").read_text())
    assert meta == {"key": "k1", "version": FEATURE_VERSION, "n_frames": 5}
    # a stale sidecar (another version) is recomputed, another key is another file
    (tmp_path / "features" / "k1.json").write_text(json.dumps({**meta, "version": -1}))
    cached_features(trial, "k1", compute)
    cached_features(trial, "k2", compute)
    assert len(calls) == 3


def test_dataset_features_are_used_as_they_are(tmp_path, handover):
    task, trials = handover
    trial = trials[0]
    trial.path = tmp_path
    shipped = np.random.default_rng(0).normal(size=(trial.n_frames, 7)).astype(np.float32)
    np.save(tmp_path / "i3d_kinetics_rgb.npy", shipped)
    model = SegmentationModel(task, {**TINY, "modalities": ["rgb"]})
    np.testing.assert_array_equal(model.raw_video(trial), shipped)
    assert model.video_source["rgb"] == "dataset"
    np.save(tmp_path / "i3d_kinetics_flow.npy", shipped[:-1])
    with pytest.raises(TrialError, match="i3d_kinetics_flow.npy"):
        dataset_features(trial, "flow")
    trial.path = None


def test_torchvision_backbone_needs_torchvision_or_says_so():
    try:
        import torchvision  # noqa: F401
    except Exception:  # noqa: BLE001
        with pytest.raises(PluginError, match="torchvision"):
            SegmentationModel(handover_task(), {"backbone": "torchvision:resnet18", "backbone_weights": "w.pth"})
    else:
        pytest.skip("torchvision is installed here")
    with pytest.raises(PluginError, match="unknown backbone"):
        SegmentationModel(handover_task(), {"backbone": "vgg_from_the_internet"})


def test_detector_scores_online_saves_and_reports_human_actions(tmp_path, handover):
    task, trials = handover
    detector = SegmentationDetector(task, {**TINY, "modalities": ["flow", "wrench", "gripper"]})
    detector.fit(trials[:6])
    raw = [s for _, s in replay(detector, trials[6])]
    assert len(raw) == trials[6].n_frames
    values = np.array([s.value for s in raw])
    assert np.all((values >= 0) & (values <= 1))
    assert raw[-1].failure_mode in {"no_approach", "no_grasp", "drop"}
    assert "human_action" in raw[-1].details and "outcome_probabilities" in raw[-1].details
    end = detector.trial_ended(None)
    segs = end.details["human_actions"]
    assert segs[0]["start_frame"] == 0 and segs[-1]["end_frame"] == trials[6].n_frames - 1
    assert all(a["end_frame"] + 1 == b["start_frame"] for a, b in zip(segs, segs[1:]))
    assert all(Segment.model_validate(s).confidence <= 1.0 for s in segs)  # what the report holds
    # the online scores equal the offline causal pass over the whole trial
    _, probs = detector.model.predict_trial(trials[6])
    np.testing.assert_allclose(values, 1.0 - probs["outcome"][:, 0], atol=1e-5)
    detector.save(tmp_path / "seg")
    loaded = SegmentationDetector.load(tmp_path / "seg", task)
    again = np.array([s.value for _, s in replay(loaded, trials[6])])
    np.testing.assert_allclose(again, values, atol=1e-6)
    metrics = loaded.evaluate(trials[6:])
    assert {"outcome_accuracy", "human_actions", "robot_actions", "accuracy_by_progress"} <= set(metrics)
    with pytest.raises(PluginError, match="causal"):
        SegmentationDetector(task, {"causal": False})
