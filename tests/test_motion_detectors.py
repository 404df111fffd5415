"""Motion detectors on the synthetic scene: e_c, e_b, flow prediction, motion expectations."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from taskmon_plugins.motion.body_residual import BodyResidualDetector
from taskmon_plugins.motion.camera_residual import CameraResidualDetector
from taskmon_plugins.motion.flow_prediction import FlowPredictionDetector
from taskmon_plugins.motion.motion_expectation import MotionExpectationDetector
from taskmon_plugins.motion.punet import ProbabilisticUNet, PUNetConfig
from taskmon_plugins.motion.synthetic import SceneEvents, synthetic_task, synthetic_trial

from taskmon.detectors.contract import Detector, replay

TINY_NET = {"filters": [4, 8], "convs_per_block": 1, "head_layers": 2, "epochs": 2, "batch": 16}


@pytest.fixture(scope="module")
def task():
    return synthetic_task(160, 120)  # small frames keep the suite fast


@pytest.fixture(scope="module")
def nominal(task):
    return [synthetic_trial(task, 60, seed=s, events=SceneEvents(hand_at=36)) for s in range(3)]


def _values(detector: Detector, trial) -> np.ndarray:
    return np.array([np.nan if s is None else (s.value if hasattr(s, "value") else float(s))
                     for _, s in replay(detector, trial)])


def test_kinematic_flags() -> None:
    assert CameraResidualDetector.kinematic and BodyResidualDetector.kinematic
    assert not FlowPredictionDetector.kinematic and not MotionExpectationDetector.kinematic


def test_camera_residual_rises_on_a_push_and_stays_low_otherwise(task) -> None:
    detector = CameraResidualDetector(task)
    calm = _values(detector, synthetic_trial(task, 50, seed=4, events=SceneEvents(hand_at=None)))
    pushed = _values(detector, synthetic_trial(task, 50, seed=4, events=SceneEvents(push_at=20, hand_at=None)))
    assert np.isnan(calm[0])
    assert np.nanmax(calm) < 0.5
    assert np.nanmax(pushed[20:28]) > 3 * np.nanmax(calm)
    np.testing.assert_allclose(pushed[:20], calm[:20])  # before the push nothing differs


def test_body_residual_sees_the_push_in_the_body_motion(task) -> None:
    detector = BodyResidualDetector(task)
    calm = _values(detector, synthetic_trial(task, 40, seed=5, events=SceneEvents(hand_at=None)))
    pushed = _values(detector, synthetic_trial(task, 40, seed=5, events=SceneEvents(push_at=20, hand_at=None)))
    assert np.nanmax(pushed[20:28]) > np.nanmax(calm[20:28]) + 0.5


def test_unet_loss_falls_on_tiny_data() -> None:
    torch.manual_seed(0)
    net = ProbabilisticUNet(PUNetConfig(filters=[4, 8], convs_per_block=1, head_layers=2))
    x = torch.zeros(16, 2, 16, 16)
    x[:, 0, 4:8, 4:8] = 0.3
    y = torch.roll(x, 2, dims=3)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(60):
        mse, kl = net.loss(x, y)
        loss = mse + 10.0 * kl / y[0].numel()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.5 * losses[0]


def test_flow_prediction_is_deterministic_with_a_seed_and_survives_save_load(task, nominal, tmp_path) -> None:
    config = {"variant": "masked", "network": TINY_NET, "seed": 3, "M": 2}
    probe = synthetic_trial(task, 30, seed=9, events=SceneEvents(fall_at=12, hand_at=None))
    first = FlowPredictionDetector(task, config)
    first.fit(nominal[:2])
    second = FlowPredictionDetector(task, config)
    second.fit(nominal[:2])
    a, b = _values(first, probe), _values(second, probe)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, _values(first, probe))  # scoring twice: same numbers
    first.save(tmp_path / "fp")
    loaded = FlowPredictionDetector.load(tmp_path / "fp", task)
    np.testing.assert_allclose(_values(loaded, probe), a, rtol=1e-5)
    assert len(first.train_losses) == 2


def test_copy_baseline_flags_a_falling_object(task) -> None:
    detector = FlowPredictionDetector(task, {"model": "copy", "variant": "masked"})
    calm = _values(detector, synthetic_trial(task, 40, seed=6, events=SceneEvents(hand_at=None)))
    fall = _values(detector, synthetic_trial(task, 40, seed=6, events=SceneEvents(fall_at=15, hand_at=None)))
    assert np.nanmax(fall[15:35]) > 2 * np.nanmax(calm[15:35])


def test_motion_expectation_flags_missing_and_unexpected_motion(task, nominal, tmp_path) -> None:
    detector = MotionExpectationDetector(task)
    detector.fit(nominal)
    detector.calibrate(nominal, target_fpr=0.0)  # threshold: the largest nominal score
    detector.save(tmp_path / "me")
    detector = MotionExpectationDetector.load(tmp_path / "me", task)
    calm = synthetic_trial(task, 60, seed=7, events=SceneEvents(hand_at=36))
    nobody = synthetic_trial(task, 60, seed=7, events=SceneEvents(hand_at=None))
    scores_calm = list(replay(detector, calm))
    scores_nobody = list(replay(detector, nobody))
    # late in hand_over the hand should have come: missing motion in the 'hand' region
    late = slice(57, 60)  # by the end of the action
    calm_late = np.array([s.value for _, s in scores_calm[late]])
    nobody_late = np.array([s.value for _, s in scores_nobody[late]])
    threshold = detector.calibration.default.threshold
    assert (nobody_late > threshold).all() and not (calm_late > threshold).any()
    sentence = scores_nobody[-1][1].evidence
    assert "missing motion" in sentence and "'hand'" in sentence and "'hand_over'" in sentence
    # named as a failure mode's signatures can name it
    assert scores_nobody[-1][1].details["expectation"] == "missing_motion:hand"
    # the report's evidence: each region's statistic against its nominal band, with the region's box
    traces = {t["name"]: t for t in scores_nobody[-1][1].details["traces"]}
    hand = traces["missing_motion:hand"]
    assert hand["unit"] == "px" and hand["value"] < hand["mean"] - hand["spread"]
    calm_hand = {t["name"]: t for t in scores_calm[-1][1].details["traces"]}["missing_motion:hand"]
    assert calm_hand["value"] >= calm_hand["mean"] - calm_hand["spread"]
    x0, y0, x1, y1 = hand["box"]
    assert 0 <= x0 < x1 <= hand["size"][0] and 0 <= y0 < y1 <= hand["size"][1] and (x1 - x0) < hand["size"][0]
    assert traces["unexpected_motion:image"]["box"] == [0, 0, *hand["size"]]
    falling = synthetic_trial(task, 60, seed=7, events=SceneEvents(fall_at=10, hand_at=36))
    scores_fall = list(replay(detector, falling))
    fall = np.array([s.value for _, s in scores_fall[12:25]])
    calm_early = np.array([s.value for _, s in scores_calm[12:25]])
    assert fall.max() > threshold and not (calm_early > threshold).any()
    worst = max(scores_fall[12:25], key=lambda item: item[1].value)[1]
    assert "unexpected motion" in worst.evidence and "'reach'" in worst.evidence
    assert worst.details["expectation"] == "unexpected_motion:image"  # reach has no region of its own


def _values_of(detector: Detector, trial, key: str = "value") -> np.ndarray:
    out = []
    for _, s in replay(detector, trial):
        out.append(np.nan if s is None else (s.value if key == "value" else s.details[key]))
    return np.array(out)


def test_missing_motion_grows_while_the_action_runs_late(task, nominal) -> None:
    """Past the nominal duration, an action without its motion falls ever further behind."""
    late = synthetic_trial(task, 90, seed=7, events=SceneEvents(hand_at=None))
    late.actions = (np.arange(90) >= 30).astype(int)  # hand_over lasts 60 frames, nominal 30
    growing = MotionExpectationDetector(task)
    growing.fit(nominal)
    flat = MotionExpectationDetector(task, {"extrapolate_missing": False})
    flat.fit(nominal)
    grows = _values_of(growing, late, "frame_deviation")
    stays = _values_of(flat, late, "frame_deviation")
    # at the nominal end both agree; 30 frames later only the extrapolating one has grown
    assert grows[60] == pytest.approx(stays[60], rel=1e-6)
    assert grows[88] > 1.3 * grows[60]
    assert stays[88] < 1.1 * stays[60]


def test_motion_still_missing_at_an_action_end_is_carried_into_the_next(task) -> None:
    spec = task.model_dump()
    spec["actions"].append({"id": 2, "name": "step_back"})
    three = type(task).model_validate(spec)

    def trial(seed: int, hand_at: int | None):
        t = synthetic_trial(three, 85, seed=seed, events=SceneEvents(hand_at=hand_at))
        # reach, hand_over (the hand rises from frame 36 to 68), step_back (nothing new moves)
        t.actions = np.digitize(np.arange(85), [30, 70])
        return t

    nominal = [trial(s, 36) for s in range(3)]
    carrying = MotionExpectationDetector(three)
    carrying.fit(nominal)
    forgetting = MotionExpectationDetector(three, {"carry_missing": False})
    forgetting.fit(nominal)
    nobody = trial(7, None)
    scores = list(replay(carrying, nobody))
    with_carry = np.array([np.nan if s is None else s.value for _, s in scores])
    without = _values_of(forgetting, nobody)
    missing_at_end = with_carry[69]
    assert missing_at_end > 2.0  # nobody came during hand_over
    assert (with_carry[70:] >= missing_at_end - 1e-9).all()  # the step back stays flagged
    # without the carry only the score window's tail remains once it has slid past hand_over
    assert without[-3:].mean() < 0.5 * missing_at_end
    assert "still unresolved from the previous action" in scores[75][1].evidence
    assert "'hand_over'" in scores[75][1].evidence and scores[75][1].details["expectation"] == "missing_motion:hand"


def test_calibration_adds_out_of_fold_scores_of_the_training_trials(task) -> None:
    """Scores of trials the statistics never saw run higher than in-sample ones; the fit itself is kept."""
    trials = [synthetic_trial(task, 40, seed=s, events=SceneEvents(hand_at=26)) for s in range(10)]
    in_sample = MotionExpectationDetector(task, {"calibration_folds": 0})
    in_sample.fit(trials)
    in_sample.calibrate(trials, target_fpr=0.0)
    folded = MotionExpectationDetector(task)
    folded.fit(trials)
    before = _values(folded, trials[0])
    folded.calibrate([], target_fpr=0.0)  # no validation trials: the folds alone set the threshold
    assert folded.calibration.default.threshold > in_sample.calibration.default.threshold
    np.testing.assert_array_equal(_values(folded, trials[0]), before)  # the final statistics are restored


def test_a_region_can_exclude_objects_inside_it(task) -> None:
    """'The books beside the one being placed': the placed book's own box is cut out of the region."""
    from types import SimpleNamespace

    from taskmon.task.model import ObjectROI

    roi = ObjectROI(name="neighbours", objects=["book"], axis="xy", margin=20, exclude=["book"], exclude_margin=2)
    boxes = {"book": np.array([60.0, 40.0, 80.0, 90.0])}
    context = SimpleNamespace(observation=SimpleNamespace(frame=np.zeros((120, 160, 3), np.uint8),
                                                          object_boxes=boxes))
    detector = MotionExpectationDetector(task)
    box = detector._box(roi, context, (160, 120))
    assert box == (40, 20, 100, 110)
    inside = detector._excluded(roi, context, (160, 120), box)
    assert inside.shape == (90, 60)
    # the book (58..82 x 38..92 with the margin) is out, its surroundings stay in
    assert not inside[38 - 20:92 - 20, 58 - 40:82 - 40].any()
    assert inside[:18, :].all() and inside[:, :18].all() and inside[:, 42:].all()
    assert detector._excluded(ObjectROI(name="n", objects=["book"]), context, (160, 120), box) is None


def test_pixel_thresholds_scale_with_the_working_width(task) -> None:
    """moving_px is pixels of a 320-wide frame: at 160 px wide the same motion moves half as many pixels."""
    from taskmon_plugins.motion.motion_expectation import MOVING, _contexts

    from taskmon.features.cache import FeatureCache

    trial = synthetic_trial(task, 20, seed=3, events=SceneEvents(fall_at=4, hand_at=None))

    def moving_fractions(config):
        detector = MotionExpectationDetector(task, config)
        cache = FeatureCache(task, detector.features)
        out = []
        for context in _contexts(detector, trial, cache):
            stats = detector._frame_stats(context)
            if stats is not None:
                out.append(stats["image"][MOVING])
        return np.array(out), detector._scale

    scaled, scale = moving_fractions({})
    unscaled, unit = moving_fractions({"reference_width": 160})  # the frames' own width: no scaling
    assert scale == pytest.approx(0.5) and unit == pytest.approx(1.0)
    assert (scaled >= unscaled).all() and (scaled > unscaled).any()
