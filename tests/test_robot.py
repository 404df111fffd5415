"""The bundled robot model: kinematics, camera frame convention, body projection and flow."""

from __future__ import annotations

import numpy as np
import pytest

from taskmon.errors import TaskmonError
from taskmon.robot import RobotModel, body_mask, expected_body_flow, project_body, project_points
from taskmon.robot.camera import scale_intrinsics

K = np.array([[268.0, 0.0, 159.5], [0.0, 268.0, 119.5], [0.0, 0.0, 1.0]])
W, H = 320, 240


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.load("bundled:mobile_manipulator")


def _arm_forward(robot: RobotModel, **extra: float) -> np.ndarray:
    values = {"torso_lift_joint": 0.15, "head_tilt_joint": 0.6, "arm_shoulder_lift_joint": 0.3,
              "arm_elbow_joint": -0.3}
    values.update(extra)
    return robot.configuration(values)


def test_joint_names_and_frames(robot: RobotModel) -> None:
    assert "torso_lift_joint" in robot.joint_names and "head_tilt_joint" in robot.joint_names
    arm = [n for n in robot.joint_names if n.startswith("arm_")]
    assert len(arm) == 6
    for frame in ("head_camera_optical", "end_effector", "wrist_ft_link", "base_link"):
        assert robot.has_frame(frame)
    with pytest.raises(TaskmonError, match="no frame"):
        robot.frame_pose(robot.neutral(), "no_such_frame")


def test_optical_frame_convention(robot: RobotModel) -> None:
    cam = robot.camera_pose(robot.neutral(), "head_camera_optical")
    # head level: optical z looks along base +x, x points right (-y), y down (-z)
    assert np.allclose(cam[:3, 2], [1, 0, 0], atol=1e-9)
    assert np.allclose(cam[:3, 0], [0, -1, 0], atol=1e-9)
    assert np.allclose(cam[:3, 1], [0, 0, -1], atol=1e-9)


def test_torso_lift_moves_camera_up(robot: RobotModel) -> None:
    low = robot.camera_pose(robot.configuration({"torso_lift_joint": 0.0}), "head_camera_optical")
    high = robot.camera_pose(robot.configuration({"torso_lift_joint": 0.2}), "head_camera_optical")
    assert high[2, 3] - low[2, 3] == pytest.approx(0.2)


def test_configuration_by_name_ignores_unknown_joints(robot: RobotModel) -> None:
    q = robot.configuration(np.array([0.1, 5.0]), names=["torso_lift_joint", "not_a_joint"])
    assert q[list(robot.joint_names).index("torso_lift_joint")] == pytest.approx(0.1)
    qs = robot.configurations(np.array([[0.1], [0.2]]), ["torso_lift_joint"])
    assert qs.shape == (2, robot.nq)


def test_body_projection_contains_end_effector(robot: RobotModel) -> None:
    q = _arm_forward(robot)
    cam = robot.camera_pose(q, "head_camera_optical")
    proj = project_body(robot, q, cam, K, W, H)
    assert proj.mask.dtype == bool and proj.mask.shape == (H, W)
    ee = robot.frame_pose(q, "end_effector")[:3, 3]
    uv, z = project_points(ee[None], cam, K)
    u, v = np.round(uv[0]).astype(int)
    assert z[0] > 0 and 0 <= u < W and 0 <= v < H
    assert proj.mask[v, u]
    assert robot.geometries[proj.link_ids[v, u]].link.startswith(("gripper", "arm_wrist"))  # the wrist may hide the tips
    assert np.array_equal(body_mask(robot, q, cam, K, W, H) > 0, proj.mask)
    depths = [p.depth for p in proj.polygons]
    assert depths == sorted(depths, reverse=True)  # painter's order: far to near


def test_body_leaves_image_when_arm_points_away(robot: RobotModel) -> None:
    q = _arm_forward(robot, arm_shoulder_pan_joint=-1.9)  # arm swung to the robot's right side
    cam = robot.camera_pose(q, "head_camera_optical")
    forward = _arm_forward(robot)
    assert project_body(robot, q, cam, K, W, H).mask.sum() < 0.3 * project_body(
        robot, forward, robot.camera_pose(forward, "head_camera_optical"), K, W, H).mask.sum()


def test_expected_flow_matches_projected_motion(robot: RobotModel) -> None:
    q0 = _arm_forward(robot)
    q1 = _arm_forward(robot, arm_shoulder_pan_joint=0.03)
    cam = robot.camera_pose(q0, "head_camera_optical")
    flow, mask = expected_body_flow(robot, q0, q1, cam, cam, K, (W, H), return_mask=True)
    assert flow.shape == (H, W, 2) and flow.dtype == np.float32
    ee0 = robot.frame_pose(q0, "end_effector")[:3, 3]
    ee1 = robot.frame_pose(q1, "end_effector")[:3, 3]
    (uv0,), _ = project_points(ee0[None], cam, K)
    (uv1,), _ = project_points(ee1[None], cam, K)
    u, v = np.round(uv0).astype(int)
    assert mask[v, u] > 0
    assert np.allclose(flow[v, u], uv1 - uv0, atol=1.0)
    # 'now' convention: lies on the frame-t body, same direction
    flow_now = expected_body_flow(robot, q0, q1, cam, cam, K, (W, H), at="now")
    u1, v1 = np.round(uv1).astype(int)
    assert np.allclose(flow_now[v1, u1], uv1 - uv0, atol=1.0)
    assert np.all(flow[mask == 0] == 0)


def test_camera_motion_alone_gives_body_flow(robot: RobotModel) -> None:
    q = _arm_forward(robot)
    cam0 = robot.camera_pose(q, "head_camera_optical")
    cam1 = cam0.copy()
    cam1[:3, 3] += cam1[:3, 0] * 0.01  # camera 1 cm to its right: the body moves left in the image
    flow = expected_body_flow(robot, q, q, cam0, cam1, K, (W, H))
    body = np.abs(flow).sum(axis=2) > 0
    assert body.any() and np.median(flow[body, 0]) < -1.0


def test_scale_intrinsics() -> None:
    K2 = scale_intrinsics(K, 320, 240, 640, 480)
    assert K2[0, 0] == pytest.approx(536.0) and K2[0, 2] == pytest.approx(319.5)


def test_load_errors(tmp_path) -> None:
    with pytest.raises(TaskmonError, match="no bundled URDF"):
        RobotModel.load("bundled:nope")
    with pytest.raises(TaskmonError, match="does not exist"):
        RobotModel.load("missing.urdf", task_file_dir=tmp_path)
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot")
    with pytest.raises(TaskmonError):
        RobotModel.load(str(bad))
    try:
        import example_robot_data  # noqa: F401
    except ImportError:
        with pytest.raises(TaskmonError, match="example-robot-data"):
            RobotModel.load("example-robot-data:tiago")
