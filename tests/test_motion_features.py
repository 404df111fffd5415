"""Motion features: flow encoding, registration, expected camera motion, body projection."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from taskmon_plugins.motion import features as motion_features
from taskmon_plugins.motion.flow import CLAMP_PX, decode, encode, to_network_input
from taskmon_plugins.motion.kinematics import expected_similarity, relative_motion
from taskmon_plugins.motion.registration import FourierMellin, from_flow, phase_correlate
from taskmon_plugins.motion.similarity import Similarity, fit_similarity
from taskmon_plugins.motion.synthetic import (
    WALL_X,
    SceneEvents,
    synthetic_task,
    synthetic_trial,
    wall_homography,
)

from taskmon.detectors.frames import replay_trial
from taskmon.features.cache import FeatureCache
from taskmon.robot.camera import intrinsics_matrix

CLASSES = {"flow": motion_features.OpticalFlowFeature, "registration": motion_features.RegistrationFeature,
           "expected_camera_motion": motion_features.ExpectedCameraMotionFeature,
           "body": motion_features.BodyProjectionFeature}


def _gif_frames(path, count: int = 12) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    frames = []
    while len(frames) < count:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY).astype(np.float32))
    return frames


def test_encoding_clamps_and_maps_to_unit_range() -> None:
    flow = np.array([[[-40.0, 0.0], [7.5, 15.0]]], dtype=np.float32)
    enc = encode(flow)
    assert enc.min() >= 0 and enc.max() <= 1
    np.testing.assert_allclose(enc, [[[0.0, 0.5], [0.75, 1.0]]])
    np.testing.assert_allclose(decode(enc), np.clip(flow, -CLAMP_PX, CLAMP_PX), atol=1e-5)
    net = to_network_input(np.zeros((240, 320, 2), np.float32))
    assert net.shape == (2, 64, 64) and np.all(net == 0.0)  # no motion is 0 after the shift


def test_phase_correlation_is_subpixel_without_bias() -> None:
    rng = np.random.default_rng(0)
    a = cv2.GaussianBlur(rng.random((120, 160)).astype(np.float32), (0, 0), 2.0)
    assert phase_correlate(a, a)[0] == pytest.approx((0.0, 0.0), abs=1e-6)
    m = np.float32([[1, 0, 1.4], [0, 1, -0.6]])
    b = cv2.warpAffine(a, m, (160, 120), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_WRAP)
    (dx, dy), strength = phase_correlate(a, b)
    assert dx == pytest.approx(1.4, abs=0.05) and dy == pytest.approx(-0.6, abs=0.05) and strength > 0.5


@pytest.mark.real
@pytest.mark.parametrize("size", [(224, 224), (320, 240)])
def test_fourier_mellin_recovers_known_similarities_on_real_frames(real_fixtures, size) -> None:
    gif = real_fixtures / "fino_net" / "place_f.gif"
    if not gif.exists():
        pytest.skip("FINO-Net clip absent")
    frame = cv2.resize(_gif_frames(gif, 6)[5], size, interpolation=cv2.INTER_AREA)
    h, w = frame.shape
    centre = ((w - 1) / 2, (h - 1) / 2)
    fm = FourierMellin()
    for true in (Similarity(3.4, -2.1, 1.0, 0.0), Similarity(1.3, 0.7, 1.03, 2.0),
                 Similarity(-2.2, 1.5, 0.97, -1.5), Similarity(0.6, 0.4, 1.0, 179.0)):
        # 179 degrees checks the 180-degree ambiguity (the corners' content changes there: looser bound)
        bound = 0.5 if abs(true.rotation) > 90 else 0.2
        warped = cv2.warpAffine(frame, true.matrix(centre), (w, h), flags=cv2.INTER_CUBIC,
                                borderMode=cv2.BORDER_REFLECT)
        est = fm(frame, warped)
        rot_err = (est.rotation - true.rotation + 180) % 360 - 180
        assert abs(rot_err) < bound, (true, est)
        assert abs(est.tx - true.tx) < 1.0 and abs(est.ty - true.ty) < 1.0, (true, est)
        assert est.scale == pytest.approx(true.scale, abs=0.005)


def test_flow_fit_registration_recovers_a_similarity() -> None:
    true = Similarity(2.0, -1.0, 1.01, 0.5)
    h, w = 120, 160
    flow = true.backward_flow(h, w)
    mask = np.zeros((h, w), bool)
    mask[:, 120:] = True
    flow[mask] = 9.0  # the body moves differently: masked out
    est = from_flow(flow, mask)
    assert est.tx == pytest.approx(2.0, abs=0.05) and est.ty == pytest.approx(-1.0, abs=0.05)
    assert est.rotation == pytest.approx(0.5, abs=0.05) and est.scale == pytest.approx(1.01, abs=1e-3)


def test_expected_camera_motion_matches_the_scene_ground_truth() -> None:
    """Kinematic Eq. 4.2 at the wall's true depth equals the wall's true image motion (a homography)."""
    task = synthetic_task()
    trial = synthetic_trial(task, 12, seed=3, events=SceneEvents(hand_at=None))
    from taskmon_plugins.motion.kinematics import CameraPoses

    poses = CameraPoses(task)
    K = intrinsics_matrix(task)
    jp = trial.per_frame("joint_positions")
    w, h = task.robot.camera.width, task.robot.camera.height
    grid = np.array([(x, y) for y in np.linspace(30, h - 30, 5) for x in np.linspace(30, w - 30, 5)])
    for i in range(1, 12):
        p0 = poses.pose(None, jp[i - 1], trial.joint_names)
        p1 = poses.pose(None, jp[i], trial.joint_names)
        H0, H1 = wall_homography(K, p0, 512), wall_homography(K, p1, 512)
        moved = cv2.perspectiveTransform(grid[None].astype(np.float64), H1 @ np.linalg.inv(H0))[0]
        truth = fit_similarity(grid, moved, ((w - 1) / 2, (h - 1) / 2))
        # depth of the wall along the optical axis at the image centre
        _, t = relative_motion(p0, p1)
        depth = (WALL_X - p0[0, 3]) / p0[0, 2]
        est = expected_similarity(p0, p1, K, (w, h), depth=depth)
        assert abs(est.tx - truth.tx) < 0.1 and abs(est.ty - truth.ty) < 0.1, (i, est, truth)
        assert abs(est.rotation - truth.rotation) < 0.05


def _run(task, trial, names):
    cache = FeatureCache(task, names, classes=CLASSES)
    return [{n: context.features.get(n) for n in names} for context in replay_trial(task, trial, cache=cache)]


def test_registration_agrees_with_kinematics_on_a_nominal_trial() -> None:
    task = synthetic_task()
    task.features["expected_camera_motion"] = {"depth": 1.5}
    trial = synthetic_trial(task, 20, seed=1, events=SceneEvents(hand_at=None))
    values = _run(task, trial, ["registration", "expected_camera_motion"])
    assert values[0]["registration"] is None and values[0]["expected_camera_motion"] is None
    errors = [abs(v["registration"].tx - v["expected_camera_motion"].tx)
              + abs(v["registration"].ty - v["expected_camera_motion"].ty) for v in values[1:]]
    assert np.median(errors) < 0.5
    # the camera really moves in this scene: agreement is not trivial
    assert np.max([abs(v["expected_camera_motion"].tx) for v in values[1:]]) > 1.0


def test_projected_body_mask_matches_the_rendered_body() -> None:
    task = synthetic_task()
    task.features["body"] = {"dilate_px": 0}
    trial = synthetic_trial(task, 6, seed=2, events=SceneEvents(hand_at=None))
    clean = synthetic_trial(task, 6, seed=2, events=SceneEvents(hand_at=None))
    values = _run(task, trial, ["body"])
    bare = _scene_without_robot(task, 6, seed=2)
    for i, v in enumerate(values):
        body = v["body"]
        assert body is not None and body.mask.any()
        # pixels the renderer coloured as body: where the frame differs from the scene without the robot
        rendered = np.abs(clean.frames[i].astype(np.int16) - bare.frames[i].astype(np.int16)).sum(axis=2) > 40  # anti-aliased rims count half
        iou = (body.mask & rendered).sum() / (body.mask | rendered).sum()
        assert iou > 0.9, (i, iou)
        if i > 0:
            assert body.flow is not None and np.abs(body.flow[body.mask]).max() > 0.0


def _scene_without_robot(task, n: int, seed: int):
    from taskmon_plugins.motion import synthetic

    original = synthetic.project_body
    try:
        synthetic.project_body = lambda *a, **k: type("P", (), {"polygons": []})()  # type: ignore[assignment]
        return synthetic_trial(task, n, seed=seed, events=SceneEvents(hand_at=None))
    finally:
        synthetic.project_body = original


def test_flow_direction_is_backward() -> None:
    """flow(I_t, I_{t-1}): a pattern moving right between frames has negative x flow."""
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur((rng.random((120, 160, 3)) * 255).astype(np.uint8), (7, 7), 0)
    moved = np.roll(base, 3, axis=1)
    from taskmon_plugins.motion.flow import FlowConfig, FlowEngine, prepare

    cfg = FlowConfig()
    engine = FlowEngine(cfg)
    flow = engine(prepare(moved, cfg), prepare(base, cfg))
    assert np.median(flow[20:-20, 20:-20, 0]) == pytest.approx(-3.0, abs=0.3)


def test_rendered_body_images_give_mask_and_body_flow() -> None:
    """Bookshelf trials carry rendered_body/ images: the mask thresholds them, their flow is the body flow."""
    from taskmon.observation import Observation

    task = synthetic_task(160, 120)
    task.features["body"] = {"dilate_px": 0, "source": "rendered"}
    cache = FeatureCache(task, ["body"], classes=CLASSES)
    cache.reset()
    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur((rng.random((60, 40, 3)) * 255).astype(np.uint8), (0, 0), 2) | 40
    values = []
    for i in range(3):
        render = np.zeros((120, 160, 3), np.uint8)
        render[30:90, 50 + 2 * i:90 + 2 * i] = texture  # the body moves 2 px right per frame
        cache.begin_frame(Observation(time=i / 30, index=i, frame=np.zeros((120, 160, 3), np.uint8),
                                      rendered_body=render))
        values.append(cache.get("body"))
        cache.end_frame()
    assert values[0].source == "rendered" and values[0].flow is None
    assert values[2].mask[30:90, 54:94].mean() > 0.95 and not values[2].mask[:, :40].any()
    assert np.median(values[2].flow[40:80, 62:86, 0]) == pytest.approx(-2.0, abs=0.3)  # backward flow
