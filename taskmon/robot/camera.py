"""Pinhole camera helpers: intrinsics from the task YAML, projection of points.

Conventions (everywhere in taskmon): a camera pose is the 4x4 pose of the
optical frame (z forward, x right, y down) in the robot base frame, so a
base-frame point p is at ``inv(pose) @ p`` in camera coordinates; pixel
(u, v) has u to the right and v down, the centre of the top-left pixel at
(0, 0).
"""

from __future__ import annotations

import numpy as np

from taskmon.errors import TaskmonError

NEAR = 0.02  # metres: points closer than this to the image plane are clipped


def intrinsics_matrix(task_or_camera: object, width: int | None = None, height: int | None = None) -> np.ndarray:
    """K (3x3) of a task's ``robot.camera`` (or a Camera model), scaled to ``width`` x ``height`` if given."""
    camera = getattr(task_or_camera, "camera", None)
    if camera is None and hasattr(task_or_camera, "robot"):
        camera = task_or_camera.robot.camera  # type: ignore[attr-defined]
    if camera is None and hasattr(task_or_camera, "intrinsics"):
        camera = task_or_camera
    if camera is None:
        raise TaskmonError("the task has no robot.camera (frame, width, height, intrinsics)")
    K = np.array(camera.intrinsics.matrix(), dtype=np.float64)
    return scale_intrinsics(K, camera.width, camera.height, width or camera.width, height or camera.height)


def scale_intrinsics(K: np.ndarray, width: int, height: int, new_width: int, new_height: int) -> np.ndarray:
    """K for the same camera with its image resized from width x height to new_width x new_height."""
    sx, sy = new_width / width, new_height / height
    out = np.array(K, dtype=np.float64).copy()
    out[0, 0] *= sx
    out[0, 2] = (out[0, 2] + 0.5) * sx - 0.5
    out[1, 1] *= sy
    out[1, 2] = (out[1, 2] + 0.5) * sy - 0.5
    return out


def to_camera(points: np.ndarray, camera_pose: np.ndarray) -> np.ndarray:
    """Base-frame points (N, 3) in camera coordinates."""
    inv = np.linalg.inv(camera_pose)
    return np.asarray(points, dtype=np.float64) @ inv[:3, :3].T + inv[:3, 3]


def project(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixel coordinates (N, 2) of camera-frame points (N, 3); points must have z > 0."""
    z = points_cam[:, 2:3]
    uv = points_cam[:, :2] / z
    return uv * np.array([K[0, 0], K[1, 1]]) + np.array([K[0, 2], K[1, 2]])


def project_points(points: np.ndarray, camera_pose: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) and depths (N,) of base-frame points; pixels of points behind the camera are NaN."""
    pc = to_camera(points, camera_pose)
    z = pc[:, 2]
    uv = np.full((len(pc), 2), np.nan)
    front = z > NEAR
    uv[front] = project(pc[front], K)
    return uv, z


def clip_near(points_cam: np.ndarray, near: float = NEAR) -> np.ndarray:
    """Points of a convex solid's vertex set, clipped to z >= near.

    The hull of the returned points is the solid's hull intersected with the
    half-space in front of the camera: vertices in front are kept, and every
    segment between a front and a behind vertex contributes its crossing
    point (segments between vertices lie inside a convex solid, so this adds
    no point outside it and includes the crossing of every true edge).
    """
    z = points_cam[:, 2]
    front = z >= near
    if front.all() or not front.any():
        return points_cam[front]
    a = points_cam[front][:, None, :]
    b = points_cam[~front][None, :, :]
    t = (near - a[..., 2]) / (b[..., 2] - a[..., 2])
    cross = a + t[..., None] * (b - a)
    return np.concatenate([points_cam[front], cross.reshape(-1, 3)])
