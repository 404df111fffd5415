"""A cheap renderer: textured planes by homography, convex faces by painter's algorithm.

Why not a real renderer: the simulator must write 100 trials of 150 frames
in well under a minute on two cores, without a GPU or an OpenGL context.
Everything in the world is a textured plane (room walls, floor) or a convex
solid; a plane maps to the image by a homography (``cv2.warpPerspective``
with a transparent border draws only where the texture lands), and a face
is one ``cv2.fillConvexPoly``. Faces are back-face culled, shaded by their
normal against a key light plus ambient light, and painted far to near
within layers (room, far background, furniture, near objects) so that large
furniture faces cannot hide the small objects standing on them.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from taskmon.robot.camera import NEAR
from taskmon.simulator.shapes import Solid


@dataclass
class TexturedPlane:
    """A rectangle ``origin + a * u_axis + b * v_axis`` (a in [0, size_u], b in [0, size_v]) with a texture."""

    origin: np.ndarray
    u_axis: np.ndarray  # unit vector along texture columns
    v_axis: np.ndarray  # unit vector along texture rows
    size_u: float
    size_v: float
    texture: np.ndarray  # (h, w, 3) uint8 RGB

    def homography(self, K: np.ndarray, world_to_cam: np.ndarray) -> np.ndarray:
        h, w = self.texture.shape[:2]
        R, t = world_to_cam[:3, :3], world_to_cam[:3, 3]
        su, sv = self.size_u / w, self.size_v / h
        # texture pixel centres are at (i + 0.5) texels
        origin = self.origin + 0.5 * su * self.u_axis + 0.5 * sv * self.v_axis
        M = np.stack([R @ self.u_axis * su, R @ self.v_axis * sv, R @ origin + t], axis=1)
        return K @ M

    def corners(self) -> np.ndarray:
        o, u, v = self.origin, self.u_axis * self.size_u, self.v_axis * self.size_v
        return np.stack([o, o + u, o + u + v, o + v])


@dataclass
class Placed:
    """A solid at a pose (4x4, base frame)."""

    solid: Solid
    pose: np.ndarray


class Renderer:
    """Draws one frame from a camera pose; holds the light and the image size."""

    def __init__(self, K: np.ndarray, width: int, height: int, light_dir: np.ndarray | None = None,
                 ambient: float = 0.55, diffuse: float = 0.5) -> None:
        self.K = np.asarray(K, dtype=np.float64)
        self.width, self.height = width, height
        light = np.array([-0.4, 0.3, 0.85]) if light_dir is None else np.asarray(light_dir, float)
        self.light = light / np.linalg.norm(light)
        self.ambient, self.diffuse = ambient, diffuse

    def shade(self, normals: np.ndarray) -> np.ndarray:
        return self.ambient + self.diffuse * np.clip(normals @ self.light, 0.0, 1.0)

    def draw_plane(self, image: np.ndarray, plane: TexturedPlane, world_to_cam: np.ndarray) -> None:
        corners = plane.corners() @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
        if (corners[:, 2] <= NEAR).all():
            return
        H = plane.homography(self.K, world_to_cam)
        if (corners[:, 2] > NEAR).all():
            uv = self._project(corners)
            x0, y0 = np.floor(uv.min(axis=0)).astype(int)
            x1, y1 = np.ceil(uv.max(axis=0)).astype(int) + 1
            x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, self.width), min(y1, self.height)
            if x1 <= x0 or y1 <= y0:
                return
            shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
            cv2.warpPerspective(plane.texture, shift @ H, (x1 - x0, y1 - y0), dst=image[y0:y1, x0:x1],
                                flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)
            return
        # Part of the plane is behind the camera: the homography would also map those points (mirrored),
        # so warp into a scratch image and copy only inside the near-clipped polygon.
        scratch = cv2.warpPerspective(plane.texture, H, (self.width, self.height), flags=cv2.INTER_LINEAR,
                                      borderMode=cv2.BORDER_CONSTANT)
        poly = _clip_polygon_near(corners)
        if len(poly) < 3:
            return
        mask = np.zeros((self.height, self.width), dtype=np.uint8)
        cv2.fillConvexPoly(mask, np.round(self._project(poly) * 16).astype(np.int32), 255, cv2.LINE_8, 4)
        cv2.copyTo(scratch, mask, image)

    def _project(self, pc: np.ndarray) -> np.ndarray:
        K = self.K
        return np.stack([pc[:, 0] / pc[:, 2] * K[0, 0] + K[0, 2], pc[:, 1] / pc[:, 2] * K[1, 1] + K[1, 2]], axis=1)

    def draw_faces(self, image: np.ndarray, faces: FaceSet, world_to_cam: np.ndarray,
                   tint: np.ndarray | None = None) -> None:
        """Cull, shade and paint a face set (layer by layer, far to near within a layer)."""
        if len(faces.faces) == 0:
            return
        R, t = world_to_cam[:3, :3], world_to_cam[:3, 3]
        cam_pos = -R.T @ t
        K = self.K
        vc = faces.vertices @ R.T + t
        z = vc[:, 2]
        front = z > NEAR
        zs = np.where(front, z, 1.0)
        uv = np.stack([vc[:, 0] / zs * K[0, 0] + K[0, 2], vc[:, 1] / zs * K[1, 1] + K[1, 2]], axis=1)
        rel = faces.centres - cam_pos
        keep = np.einsum("ij,ij->i", rel, faces.normals) < 0
        # poses may scale unit parts (people's limbs): normals keep their direction, not their length
        face_front = front[faces.faces]
        all_front = face_front.all(axis=1)
        keep &= face_front.any(axis=1)
        fuv = uv[faces.faces]  # (F, L, 2)
        lo, hi = fuv.min(axis=1), fuv.max(axis=1)
        inside = (hi[:, 0] >= 0) & (hi[:, 1] >= 0) & (lo[:, 0] <= self.width) & (lo[:, 1] <= self.height)
        keep &= inside | ~all_front
        idx = np.flatnonzero(keep)
        if len(idx) == 0:
            return
        normals = faces.normals[idx]
        normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        light = self.ambient + self.diffuse * np.clip(normals @ self.light, 0.0, 1.0)
        colors = faces.colors[idx] * light[:, None]
        if tint is not None:
            colors = colors * tint
        colors = np.minimum(colors, 255.0)
        depth = np.einsum("ij,ij->i", rel[idx], rel[idx])
        order = np.lexsort((-depth, faces.layers[idx]))
        ordered = idx[order]
        pts_all = np.round(fuv[ordered] * 16).astype(np.int32)
        fill = cv2.fillConvexPoly
        for pts, c, k, front_only in zip(pts_all, colors[order].tolist(), ordered.tolist(),
                                         all_front[ordered].tolist()):
            if not front_only:
                poly = _clip_polygon_near(vc[faces.faces[k]])
                if len(poly) < 3:
                    continue
                pts = np.round(self._project(poly) * 16).astype(np.int32)
            fill(image, pts, c, cv2.LINE_8, 4)


@dataclass
class FaceSet:
    """Faces of many solids in one frame of reference, padded to equal length (last vertex repeated)."""

    vertices: np.ndarray  # (N, 3)
    faces: np.ndarray  # (F, L) int
    normals: np.ndarray  # (F, 3)
    centres: np.ndarray  # (F, 3)
    colors: np.ndarray  # (F, 3)
    layers: np.ndarray  # (F,) int

    @classmethod
    def of(cls, solid: Solid) -> FaceSet:
        cached = getattr(solid, "_faceset", None)
        if cached is not None:
            return cached
        width = max((len(f) for f in solid.faces), default=3)
        padded = np.empty((len(solid.faces), width), dtype=np.int64)
        for i, f in enumerate(solid.faces):
            padded[i, :len(f)] = f
            padded[i, len(f):] = f[-1]
        fs = cls(solid.vertices, padded, solid.normals, solid.centres, solid.colors,
                 np.full(len(solid.faces), solid.layer, dtype=np.int64))
        solid._faceset = fs  # type: ignore[attr-defined]
        return fs

    def moved(self, pose: np.ndarray) -> FaceSet:
        R, t = pose[:3, :3], pose[:3, 3]
        return FaceSet(self.vertices @ R.T + t, self.faces, self.normals @ R.T, self.centres @ R.T + t,
                       self.colors, self.layers)

    @classmethod
    def concat(cls, sets: list[FaceSet]) -> FaceSet:
        sets = [s for s in sets if len(s.faces)]
        if not sets:
            return cls(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), np.zeros((0, 3)), np.zeros((0, 3)),
                       np.zeros((0, 3)), np.zeros(0, dtype=np.int64))
        width = max(s.faces.shape[1] for s in sets)
        faces, offset = [], 0
        for s in sets:
            f = s.faces
            if f.shape[1] < width:
                f = np.concatenate([f, np.repeat(f[:, -1:], width - f.shape[1], axis=1)], axis=1)
            faces.append(f + offset)
            offset += len(s.vertices)
        return cls(np.concatenate([s.vertices for s in sets]), np.concatenate(faces),
                   np.concatenate([s.normals for s in sets]), np.concatenate([s.centres for s in sets]),
                   np.concatenate([s.colors for s in sets]), np.concatenate([s.layers for s in sets]))

    @classmethod
    def of_placed(cls, placed: list[Placed]) -> FaceSet:
        return cls.concat([cls.of(p.solid).moved(p.pose) for p in placed if p.solid.faces])


class RigidParts:
    """Solids that move rigidly, each with its own pose per frame (robot links, tracked objects)."""

    def __init__(self, solids: list[Solid]) -> None:
        self.solids = solids
        sets = [FaceSet.of(s) for s in solids]
        self.local = FaceSet.concat(sets)
        self.vertex_part = np.concatenate([np.full(len(s.vertices), i) for i, s in enumerate(sets)]) \
            if sets else np.zeros(0, dtype=np.int64)
        self.face_part = np.concatenate([np.full(len(s.faces), i) for i, s in enumerate(sets)]) \
            if sets else np.zeros(0, dtype=np.int64)

    def at(self, poses: np.ndarray, visible: np.ndarray | None = None) -> FaceSet:
        """The face set with part i at ``poses[i]``; faces of invisible parts are dropped."""
        L = self.local
        R, t = poses[:, :3, :3], poses[:, :3, 3]
        vp, fp = self.vertex_part, self.face_part
        verts = np.einsum("nij,nj->ni", R[vp], L.vertices) + t[vp]
        normals = np.einsum("nij,nj->ni", R[fp], L.normals)
        centres = np.einsum("nij,nj->ni", R[fp], L.centres) + t[fp]
        fs = FaceSet(verts, L.faces, normals, centres, L.colors, L.layers)
        if visible is not None and not visible.all():
            keep = visible[fp]
            fs = FaceSet(verts, L.faces[keep], normals[keep], centres[keep], L.colors[keep], L.layers[keep])
        return fs


def _clip_polygon_near(poly: np.ndarray, near: float = NEAR) -> np.ndarray:
    """Sutherland-Hodgman clip of a planar polygon (camera coordinates) against z >= near."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            s = (near - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


def solid_box_2d(solid: Solid, pose: np.ndarray, world_to_cam: np.ndarray, K: np.ndarray, width: int,
                 height: int) -> np.ndarray:
    """Image box [x0, y0, x1, y1] of a solid (its projected vertices clipped to the image), NaN if unseen."""
    vc = (solid.vertices @ pose[:3, :3].T + pose[:3, 3]) @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
    return points_box_2d(vc, K, width, height)


def points_box_2d(vc: np.ndarray, K: np.ndarray, width: int, height: int) -> np.ndarray:
    front = vc[vc[:, 2] > NEAR]
    if len(front) == 0:
        return np.full(4, np.nan)
    u = front[:, 0] / front[:, 2] * K[0, 0] + K[0, 2]
    v = front[:, 1] / front[:, 2] * K[1, 1] + K[1, 2]
    x0, x1, y0, y1 = u.min(), u.max(), v.min(), v.max()
    if x1 < 0 or y1 < 0 or x0 > width - 1 or y0 > height - 1:
        return np.full(4, np.nan)
    return np.array([max(x0, 0.0), max(y0, 0.0), min(x1, width - 1.0), min(y1, height - 1.0)])
