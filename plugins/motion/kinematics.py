"""Where the camera is, and how the scene should move in the image because it moved.

Camera pose per frame: the recorded 4x4 pose when the trial has one
(``camera_matrix.npy``), otherwise forward kinematics of the task's URDF at
the recorded joint positions (pinocchio, through :mod:`taskmon.robot`).

Expected image motion of a static scene (thesis Eq. 4.1/4.2): a pixel x of
frame t-1 at an assumed uniform depth Z moves to x' ~ K R K^-1 x + K t / Z,
where (R, t) takes camera t-1 coordinates to camera t coordinates. A
similarity fitted to a grid of such correspondences is directly comparable
with the registration of the two frames.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from taskmon_plugins.motion.similarity import Similarity, fit_similarity

from taskmon.errors import TaskmonError
from taskmon.robot.camera import intrinsics_matrix
from taskmon.robot.model import RobotModel
from taskmon.task.model import TaskModel

DEFAULT_DEPTH_M = 0.5


@lru_cache(maxsize=8)
def _load_model(urdf: str, task_dir: str | None) -> RobotModel:
    return RobotModel.load(urdf, task_dir)


def robot_model(task: TaskModel) -> RobotModel | None:
    """The task's robot model (loaded once per process), or None when the task names no URDF."""
    urdf = getattr(task.robot, "urdf", None)
    if not urdf:
        return None
    source = getattr(task, "_source_path", None)
    task_dir = str(Path(source).parent) if source else None
    return _load_model(str(urdf), task_dir)


def working_size(frame_shape: tuple[int, ...] | None, task: TaskModel, width: int) -> tuple[int, int]:
    """(width, height) the motion features work at: the frame (or the task's camera) downscaled to ``width``."""
    if frame_shape is not None:
        h, w = int(frame_shape[0]), int(frame_shape[1])
    elif task.robot.camera is not None:
        w, h = task.robot.camera.width, task.robot.camera.height
    else:
        raise TaskmonError("motion features need camera frames or robot.camera in the task")
    if width and w > width:
        return width, int(round(h * width / w))
    return w, h


def intrinsics_at(task: TaskModel, size: tuple[int, int]) -> np.ndarray:
    return intrinsics_matrix(task, size[0], size[1])


class CameraPoses:
    """Camera pose of an observation: recorded, or forward kinematics of the joint positions."""

    def __init__(self, task: TaskModel, config: Mapping[str, Any] | None = None) -> None:
        config = dict(config or {})
        self.task = task
        self.source = str(config.get("pose_source", "auto"))  # auto | recorded | kinematics
        self.joint_names: tuple[str, ...] | None = tuple(config["joint_names"]) if config.get("joint_names") else None
        self._model: RobotModel | None = None
        self._model_loaded = False

    @property
    def model(self) -> RobotModel | None:
        if not self._model_loaded:
            self._model_loaded = True
            try:
                self._model = robot_model(self.task)
            except TaskmonError:
                if self.source == "kinematics":
                    raise
                self._model = None
        return self._model

    def configuration(self, joint_positions: np.ndarray | None, names: tuple[str, ...]) -> np.ndarray | None:
        model = self.model
        if model is None or joint_positions is None:
            return None
        names = self.joint_names or names or model.joint_names
        if len(names) != len(joint_positions):
            raise TaskmonError(f"joint_positions has {len(joint_positions)} values but {len(names)} joint names; "
                               f"set features.<feature>.joint_names in the task")
        return model.configuration(np.asarray(joint_positions, dtype=np.float64), names)

    def pose(self, camera_pose: np.ndarray | None, joint_positions: np.ndarray | None,
             names: tuple[str, ...]) -> np.ndarray | None:
        if camera_pose is not None and self.source != "kinematics":
            return np.asarray(camera_pose, dtype=np.float64)
        if self.source == "recorded":
            return None
        q = self.configuration(joint_positions, names)
        camera = self.task.robot.camera
        if q is None or camera is None or self.model is None:
            return None
        return self.model.camera_pose(q, camera.frame, self.task.robot.base_frame)


def relative_motion(pose_prev: np.ndarray, pose_now: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) mapping camera t-1 coordinates to camera t coordinates."""
    rel = np.linalg.inv(pose_now) @ pose_prev
    return rel[:3, :3], rel[:3, 3]


def expected_pixel_motion(points: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray,
                          depth: float, rotation: bool = True) -> np.ndarray:
    """Where pixels (N, 2) of frame t-1 at depth ``depth`` land in frame t (Eq. 4.2, dehomogenised)."""
    homog = np.c_[points, np.ones(len(points))]
    rays = homog @ np.linalg.inv(K).T  # K^-1 x, z = 1
    R_used = R if rotation else np.eye(3)
    cam = rays @ R_used.T + t / depth  # R K^-1 x + t / Z (scaled by 1/Z)
    proj = cam @ K.T
    return proj[:, :2] / proj[:, 2:3]


def expected_similarity(pose_prev: np.ndarray, pose_now: np.ndarray, K: np.ndarray, size: tuple[int, int],
                        depth: float = DEFAULT_DEPTH_M, grid: int = 5, rotation: bool = True) -> Similarity:
    """Similarity (about the image centre) a static scene at depth ``depth`` would show from the camera motion."""
    w, h = size
    xs = np.linspace(0.1 * w, 0.9 * w, grid)
    ys = np.linspace(0.1 * h, 0.9 * h, grid)
    src = np.array([(x, y) for y in ys for x in xs])
    R, t = relative_motion(pose_prev, pose_now)
    dst = expected_pixel_motion(src, K, R, t, depth, rotation)
    return fit_similarity(src, dst, ((w - 1) / 2.0, (h - 1) / 2.0))
