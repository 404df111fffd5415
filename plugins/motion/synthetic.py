"""A tiny synthetic scene for the motion plugins' tests and benchmarks.

A textured wall faces the bundled mobile manipulator at a known distance;
the head pans and tilts (the camera moves), the arm sweeps through the
view. Frames are exact: the wall is drawn by its homography from the true
camera pose, the body by the projected URDF, so expected camera motion and
the body mask have a ground truth. Perturbations: a push (the true camera
pose jolts while the joint readings do not show it), an object falling
across the view, and a person's hand that comes into a region (or not).
The full simulator (``taskmon simulate``) is the reference for
evaluation; this scene only needs numpy and OpenCV and takes milliseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from taskmon_plugins.motion.kinematics import robot_model

from taskmon.robot.camera import intrinsics_matrix
from taskmon.robot.projection import project_body
from taskmon.task.model import TaskModel
from taskmon.trial.trial import JOINT_POSITIONS, FrameSource, Labels, Stream, Trial

WALL_X = 1.5  # metres in front of the base
CAMERA_FRAME = "head_camera_optical"


def synthetic_task(width: int = 320, height: int = 240, fps: float = 30.0) -> TaskModel:
    """A two-action task (reach, hand_over) on the bundled robot, with a region where a hand should appear."""
    f = 0.9 * width
    return TaskModel.model_validate({
        "schema_version": 1,
        "task": "synthetic_motion",
        "robot": {"name": "mobile_manipulator", "urdf": "bundled:mobile_manipulator",
                  "camera": {"frame": CAMERA_FRAME, "width": width, "height": height,
                             "intrinsics": {"fx": f, "fy": f, "cx": (width - 1) / 2, "cy": (height - 1) / 2},
                             "fps": fps}},
        "modalities": ["video", "joints"],
        "actions": [
            {"id": 0, "name": "reach", "motions": {"camera": "moving"}},
            {"id": 1, "name": "hand_over",
             "rois": [{"name": "hand", "box": [0, 0, width // 3, height]}],
             "motions": {"scene": [{"roi": "hand", "expected": "some"}]}},
        ],
    })


def _texture(rng: np.random.Generator, size: int = 512) -> np.ndarray:
    noise = rng.random((size // 8, size // 8, 3))
    tex = cv2.resize((noise * 255).astype(np.uint8), (size, size), interpolation=cv2.INTER_CUBIC)
    for _ in range(40):
        x, y = rng.integers(0, size, 2)
        cv2.circle(tex, (int(x), int(y)), int(rng.integers(4, 30)), tuple(int(c) for c in rng.integers(0, 255, 3)),
                   -1)
    return cv2.GaussianBlur(tex, (3, 3), 0)


def wall_homography(K: np.ndarray, camera_pose: np.ndarray, tex_size: int, extent: float = 4.0) -> np.ndarray:
    """Texture pixels -> image pixels for the wall plane x = WALL_X (texture spans extent x extent metres)."""
    world_to_cam = np.linalg.inv(camera_pose)
    s = extent / tex_size
    origin = np.array([WALL_X, extent / 2, 1.0 + extent / 2])  # top-left corner (y left, z up)
    u_axis, v_axis = np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, -1.0])
    R, t = world_to_cam[:3, :3], world_to_cam[:3, 3]
    M = np.stack([R @ u_axis * s, R @ v_axis * s, R @ origin + t], axis=1)
    return K @ M


@dataclass
class SceneEvents:
    push_at: int | None = None  # frame where the camera is jolted (not in the joint readings)
    push_px: float = 6.0
    fall_at: int | None = None  # frame where an object starts falling across the view
    hand_at: int | None = 60  # frame where a hand enters the 'hand' region (None: it never comes)


def synthetic_trial(task: TaskModel, n_frames: int = 90, seed: int = 0, events: SceneEvents | None = None,
                    name: str | None = None) -> Trial:
    events = events or SceneEvents()
    rng = np.random.default_rng(seed)
    model = robot_model(task)
    assert model is not None and task.robot.camera is not None
    cam = task.robot.camera
    K = intrinsics_matrix(task)
    tex = _texture(rng)
    t = np.arange(n_frames) / cam.fps
    phase = rng.uniform(0, 2 * np.pi)
    names = model.joint_names
    values = np.zeros((n_frames, len(names)))
    idx = {n: i for i, n in enumerate(names)}
    values[:, idx["head_pan_joint"]] = 0.2 * np.sin(1.2 * t + phase)
    values[:, idx["head_tilt_joint"]] = 0.25 + 0.04 * np.sin(0.5 * t)
    values[:, idx["arm_shoulder_pan_joint"]] = -0.3 + 0.35 * np.sin(0.6 * t + phase)
    values[:, idx["arm_shoulder_lift_joint"]] = 0.4
    values[:, idx["arm_elbow_joint"]] = -0.6
    frames = np.empty((n_frames, cam.height, cam.width, 3), dtype=np.uint8)
    poses = np.empty((n_frames, 4, 4))
    anomalous = np.zeros(n_frames, dtype=bool)
    colors = [tuple(int(c * 255) for c in g.color) for g in model.geometries]
    for i in range(n_frames):
        q = model.configuration(values[i], names)
        pose = model.camera_pose(q, CAMERA_FRAME)
        true_pose = pose.copy()
        if events.push_at is not None and events.push_at <= i < events.push_at + 8:
            # a push rotates the head a little without the encoders seeing it
            k = np.sin(np.pi * (i - events.push_at) / 8)
            angle = k * events.push_px * (cam.width / 320.0) / K[0, 0]
            Rz = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
            true_pose[:3, :3] = pose[:3, :3] @ Rz
            anomalous[i] = True
        poses[i] = pose
        H = wall_homography(K, true_pose, tex.shape[0])
        img = cv2.warpPerspective(tex, H, (cam.width, cam.height), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_REFLECT)
        u = cam.width / 320.0  # drawings scale with the image
        if events.fall_at is not None and i >= events.fall_at:
            k = i - events.fall_at
            y = int(u * (20 + 0.6 * k * k))
            if y < cam.height + 20 * u:
                cv2.rectangle(img, (int(200 * u), int(y - 20 * u)), (int(240 * u), int(y + 20 * u)), (200, 40, 40), -1)
                anomalous[i] = True
        if events.hand_at is not None and i >= events.hand_at:
            # the hand rises into the left third of the view (vertically: the head pans horizontally)
            y = int(cam.height - u * min(130, 4 * (i - events.hand_at)))
            for ring, colour in enumerate(((220, 180, 150), (120, 80, 60), (230, 200, 170), (90, 60, 40))):
                k = 1.0 - 0.25 * ring  # concentric rings: texture the flow can follow
                cv2.ellipse(img, (int(50 * u), y), (max(int(18 * u * k), 1), max(int(30 * u * k), 1)), 0, 0, 360,
                            colour, -1)
        body = project_body(model, q, true_pose, K, cam.width, cam.height)
        for p in body.polygons:
            cv2.fillConvexPoly(img, np.round(p.points * 16).astype(np.int32), colors[p.geometry], cv2.LINE_AA, 4)
        frames[i] = img
    actions = (t >= t[n_frames // 2]).astype(int)
    if events.hand_at is None:
        anomalous |= actions == 1
    labels = Labels(outcome=int(anomalous.any()), anomalies=_runs(anomalous))
    return Trial(name=name or f"synthetic_{seed}", frame_times=t, frames=FrameSource.from_array(frames),
                 streams={JOINT_POSITIONS: Stream(t, values, names)}, joint_names=names, actions=actions,
                 camera_poses=None, labels=labels, task=task.task)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    out, start = [], None
    for i, m in enumerate(mask):
        if m and start is None:
            start = i
        if not m and start is not None:
            out.append((start, i - 1))
            start = None
    if start is not None:
        out.append((start, len(mask) - 1))
    return out
