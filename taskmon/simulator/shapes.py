"""Solids of the simulated world and the rigid transforms that place them.

Every object is a convex solid (vertices plus outward faces) with a colour
per face; its pose per frame is a 4x4 matrix in the robot base frame (x
forward, y left, z up, floor at z = 0). Boxes and prisms are all the world
needs: the renderer shades them by face normal, which is what makes a
shelf, a book or an arm recognisable at 320x240.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from taskmon.robot.model import box_mesh, cylinder_mesh

# Painting layers, back to front; faces within a layer are sorted by depth.
ROOM, FAR, FURNITURE, NEAR_OBJECTS = 0, 1, 2, 3


@dataclass
class Solid:
    """A convex solid in its own frame."""

    vertices: np.ndarray  # (N, 3)
    faces: list[np.ndarray]
    colors: np.ndarray  # (F, 3) RGB 0..255, one per face
    name: str = ""  # object name reported in object_boxes.json ("" for scenery)
    layer: int = NEAR_OBJECTS

    def __post_init__(self) -> None:
        # Face normals and centres in the solid's frame, so a pose moves them without recomputing per face
        # (vectorised per face length: people and limbs are rebuilt every frame).
        n_faces = len(self.faces)
        self.normals = np.zeros((n_faces, 3))
        self.centres = np.zeros((n_faces, 3))
        lengths = np.array([len(f) for f in self.faces])
        for length in np.unique(lengths):
            idx = np.flatnonzero(lengths == length)
            p = self.vertices[np.stack([self.faces[i] for i in idx])]
            n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
            self.normals[idx] = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            self.centres[idx] = p.mean(axis=1)
        self.colors = np.asarray(self.colors, dtype=np.float64).reshape(-1, 3)


def box(size: tuple[float, float, float], color: tuple[float, float, float] | np.ndarray, name: str = "",
        layer: int = NEAR_OBJECTS, face_colors: dict[int, tuple[float, float, float]] | None = None) -> Solid:
    """A box centred at its frame's origin; ``face_colors`` overrides faces (0 -x, 1 +x, 2 -y, 3 +y, 4 -z, 5 +z)."""
    v, f = box_mesh(size)
    colors = np.tile(np.asarray(color, dtype=np.float64), (6, 1))
    for i, c in (face_colors or {}).items():
        colors[i] = c
    return Solid(v, f, colors, name, layer)


def cylinder(radius: float, length: float, color: tuple[float, float, float], name: str = "",
             layer: int = NEAR_OBJECTS, segments: int = 12) -> Solid:
    """A prism approximating a cylinder along its frame's z axis, centred at the origin."""
    v, f = cylinder_mesh(radius, length, segments)
    return Solid(v, f, np.tile(np.asarray(color, dtype=np.float64), (len(f), 1)), name, layer)


def open_box(size: tuple[float, float, float], wall: float, color: tuple[float, float, float],
             name: str = "", layer: int = FURNITURE) -> list[tuple[Solid, np.ndarray]]:
    """A container open at the top: a bottom and four walls, each with its offset from the container frame."""
    sx, sy, sz = size
    darker = tuple(c * 0.8 for c in color)
    parts = [(box((sx, sy, wall), darker, name, layer), translation(0, 0, wall / 2)),
             (box((wall, sy, sz), color, name, layer), translation(-sx / 2 + wall / 2, 0, sz / 2)),
             (box((wall, sy, sz), color, name, layer), translation(sx / 2 - wall / 2, 0, sz / 2)),
             (box((sx - 2 * wall, wall, sz), color, name, layer), translation(0, -sy / 2 + wall / 2, sz / 2)),
             (box((sx - 2 * wall, wall, sz), color, name, layer), translation(0, sy / 2 - wall / 2, sz / 2))]
    return parts


def translation(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    T = np.eye(4)
    T[1:3, 1:3] = [[c, -s], [s, c]]
    return T


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    T = np.eye(4)
    T[0, 0], T[0, 2], T[2, 0], T[2, 2] = c, s, -s, c
    return T


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def pose(x: float, y: float, z: float, yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """Translation then yaw (z), pitch (y), roll (x)."""
    return translation(x, y, z) @ rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def segment_frame(p0: np.ndarray, p1: np.ndarray, up: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Frame with x along p0 -> p1, centred at the midpoint, and the segment length (for limbs)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = p1 - p0
    length = float(np.linalg.norm(d))
    x = d / max(length, 1e-9)
    ref = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, float)
    if abs(float(x @ ref)) > 0.95:
        ref = np.array([0.0, 1.0, 0.0])
    y = np.cross(ref, x)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, (p0 + p1) / 2
    return T, length


def two_link_elbow(shoulder: np.ndarray, hand: np.ndarray, l1: float, l2: float,
                   bend: np.ndarray) -> np.ndarray:
    """Elbow position of a two-segment limb reaching from shoulder to hand, bending towards ``bend``."""
    shoulder, hand = np.asarray(shoulder, float), np.asarray(hand, float)
    d = hand - shoulder
    dist = float(np.linalg.norm(d))
    dist_c = min(max(dist, 1e-6), l1 + l2 - 1e-6)
    u = d / max(dist, 1e-9)
    a = (l1 ** 2 - l2 ** 2 + dist_c ** 2) / (2 * dist_c)
    h = math.sqrt(max(l1 ** 2 - a ** 2, 0.0))
    b = np.asarray(bend, float) - (np.asarray(bend, float) @ u) * u
    nb = np.linalg.norm(b)
    b = b / nb if nb > 1e-9 else np.array([0.0, 0.0, -1.0])
    return shoulder + u * a + b * h


def slerp_pose(T0: np.ndarray, T1: np.ndarray, s: float) -> np.ndarray:
    """Interpolate two poses (linear in translation, rotation about the relative axis)."""
    R = T0[:3, :3].T @ T1[:3, :3]
    angle = math.acos(max(-1.0, min(1.0, (np.trace(R) - 1) / 2)))
    out = np.eye(4)
    out[:3, 3] = (1 - s) * T0[:3, 3] + s * T1[:3, 3]
    if angle < 1e-9:
        out[:3, :3] = T0[:3, :3]
        return out
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2 * math.sin(angle))
    out[:3, :3] = T0[:3, :3] @ axis_angle(axis, s * angle)
    return out


def axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = np.asarray(axis, float) / max(np.linalg.norm(axis), 1e-12)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K
