"""The robot's own body in the camera image, from its URDF geometry.

The thesis rendered the robot's meshes with pyrender to know where its body
is in the image and how it moves (section 4.3.2). A convex hull per link
geometry, projected with a pinhole model and painted far to near (painter's
algorithm), gives the same mask at a fraction of the cost (about 1-3 ms at
320x240) and, with the same vertices projected at two configurations, the
body's expected optical flow.

Flow convention (the one of ``cv2.calcOpticalFlow*(prev, next)``):
:func:`expected_body_flow` with ``at="prev"`` (default) returns, at each
body pixel x of frame t-1, the displacement such that the body point seen
at x in frame t-1 is seen at x + flow in frame t; pixels off the body are 0.
With ``at="now"`` the flow lies on the body pixels of frame t and keeps the
same direction (t-1 -> t): the point at x in frame t came from x - flow.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import cv2
import numpy as np

from taskmon.robot.camera import NEAR, clip_near, project, to_camera
from taskmon.robot.model import RobotModel


@dataclass
class BodyPolygon:
    """The projected convex hull of one link geometry."""

    geometry: int  # index into RobotModel.geometries
    link: str
    points: np.ndarray  # (n, 2) float pixel coordinates, hull order
    depth: float  # mean depth of its vertices in metres (painter's key)


@dataclass
class BodyProjection:
    """Where the robot's body is in one image.

    ``mask`` is True on body pixels; ``link_ids`` holds, per pixel, the index
    (into :attr:`RobotModel.geometries`) of the nearest geometry painted
    there, -1 off the body; ``polygons`` are far to near (painter's order).
    """

    mask: np.ndarray  # (H, W) bool
    link_ids: np.ndarray  # (H, W) int16
    polygons: list[BodyPolygon] = field(default_factory=list)

    @property
    def order(self) -> list[int]:
        """Geometry indices far to near (the painting order)."""
        return [p.geometry for p in self.polygons]

    def __iter__(self) -> Iterator[object]:
        """Unpacks as ``mask, polygons, order``."""
        return iter((self.mask, self.polygons, self.order))


def _camera_vertices(model: RobotModel, q: np.ndarray, camera_pose: np.ndarray) -> list[np.ndarray]:
    inv = np.linalg.inv(camera_pose)
    poses = model.link_poses(q)
    out = []
    for g, T in zip(model.geometries, poses):
        M = inv @ T
        out.append(g.vertices @ M[:3, :3].T + M[:3, 3])
    return out


def _hull(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray | None:
    pts = clip_near(points_cam)
    if len(pts) < 3:
        return None
    uv = project(pts, K).astype(np.float32)
    if not np.all(np.isfinite(uv)) or np.abs(uv).max() > 1e5:
        return None
    return cv2.convexHull(uv).reshape(-1, 2)


def body_polygons(model: RobotModel, q: np.ndarray, camera_pose: np.ndarray, K: np.ndarray,
                  width: int, height: int) -> list[BodyPolygon]:
    """Projected hull of each geometry in front of the camera that touches the image, far to near."""
    polys = []
    for i, pc in enumerate(_camera_vertices(model, q, camera_pose)):
        if not (pc[:, 2] > NEAR).any():
            continue
        hull = _hull(pc, K)
        if hull is None:
            continue
        lo, hi = hull.min(axis=0), hull.max(axis=0)
        if hi[0] < 0 or hi[1] < 0 or lo[0] > width - 1 or lo[1] > height - 1:
            continue
        polys.append(BodyPolygon(i, model.geometries[i].link, hull.astype(np.float64),
                                 float(np.mean(np.maximum(pc[:, 2], NEAR)))))
    polys.sort(key=lambda p: -p.depth)
    return polys


def _fill(image: np.ndarray, points: np.ndarray, value: int | float) -> None:
    # 4 fractional bits keep sub-pixel hull positions.
    cv2.fillConvexPoly(image, np.round(points * 16).astype(np.int32), value, lineType=cv2.LINE_8, shift=4)


def project_body(model: RobotModel, q: np.ndarray, camera_pose: np.ndarray, K: np.ndarray,
                 width: int, height: int) -> BodyProjection:
    """Mask, per-pixel link ids and polygons of the robot's body at configuration ``q``."""
    polys = body_polygons(model, q, camera_pose, K, width, height)
    ids = np.full((height, width), -1, dtype=np.int16)
    for p in polys:
        _fill(ids, p.points, int(p.geometry))
    return BodyProjection(mask=ids >= 0, link_ids=ids, polygons=polys)


def body_mask(model: RobotModel, q: np.ndarray, camera_pose: np.ndarray, K: np.ndarray,
              width: int, height: int) -> np.ndarray:
    """(H, W) uint8 mask, 255 on the body: the cheap path when link ids are not needed."""
    mask = np.zeros((height, width), dtype=np.uint8)
    for p in body_polygons(model, q, camera_pose, K, width, height):
        _fill(mask, p.points, 255)
    return mask


def _affine(src: np.ndarray, dst: np.ndarray) -> np.ndarray | None:
    """Least-squares 2x3 affine map src -> dst (both (n, 2))."""
    if len(src) < 3:
        return None
    A = np.c_[src, np.ones(len(src))]
    sol, *_ = np.linalg.lstsq(A, dst, rcond=None)
    return sol.T  # (2, 3)


def expected_body_flow(model: RobotModel, q_prev: np.ndarray, q_now: np.ndarray, cam_prev: np.ndarray,
                       cam_now: np.ndarray, K: np.ndarray, size: tuple[int, int], at: str = "prev",
                       return_mask: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Optical flow (H, W, 2) float32 of the body from frame t-1 to frame t (see the module docstring).

    ``size`` is (width, height). Each geometry's vertices are projected at
    both configurations and camera poses; the displacement over the
    geometry's pixels is the least-squares affine map between the two
    vertex sets (exact for a planar face, close for a small solid), painted
    far to near so nearer links win. With ``return_mask`` the body mask of
    the frame the flow lies on comes too.
    """
    width, height = size
    if at not in ("prev", "now"):
        raise ValueError("at must be 'prev' or 'now'")
    v_prev = _camera_vertices(model, q_prev, cam_prev)
    v_now = _camera_vertices(model, q_now, cam_now)
    flow = np.zeros((height, width, 2), dtype=np.float32)
    mask = np.zeros((height, width), dtype=np.uint8)
    items = []
    for a, b in zip(v_prev, v_now):
        base = a if at == "prev" else b
        if not (base[:, 2] > NEAR).any():
            continue
        hull = _hull(base, K)
        if hull is None:
            continue
        ok = (a[:, 2] > NEAR) & (b[:, 2] > NEAR)
        if ok.sum() < 3:
            continue
        ua, ub = project(a[ok], K), project(b[ok], K)
        src, dst = (ua, ub) if at == "prev" else (ub, ua)
        A = _affine(src, dst)
        if A is None:
            continue
        items.append((float(np.mean(np.maximum(base[:, 2], NEAR))), hull, A))
    items.sort(key=lambda it: -it[0])
    for _, hull, A in items:
        x0, y0 = np.floor(hull.min(axis=0)).astype(int)
        x1, y1 = np.ceil(hull.max(axis=0)).astype(int)
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, width - 1), min(y1, height - 1)
        if x1 < x0 or y1 < y0:
            continue
        local = np.zeros((y1 - y0 + 1, x1 - x0 + 1), dtype=np.uint8)
        _fill(local, hull - [x0, y0], 1)
        sel = local.astype(bool)
        if not sel.any():
            continue
        ys, xs = np.nonzero(sel)
        xs = xs + x0
        ys = ys + y0
        dx = A[0, 0] * xs + A[0, 1] * ys + A[0, 2] - xs
        dy = A[1, 0] * xs + A[1, 1] * ys + A[1, 2] - ys
        if at == "now":  # A maps now -> prev; flow keeps the t-1 -> t direction
            dx, dy = -dx, -dy
        flow[ys, xs, 0] = dx
        flow[ys, xs, 1] = dy
        mask[ys, xs] = 255
    if return_mask:
        return flow, mask
    return flow


def hand_geometries(model: RobotModel, frame: str) -> list[int]:
    """Indices (into :attr:`RobotModel.geometries`) of the hand that carries ``frame``.

    The hand is the first link at or above ``frame`` that has geometry (climbing fixed joints from a
    frame-only link such as ``end_effector`` or ``tool0``) and every link below it: the gripper and its
    fingers. Empty when no link up the fixed chain has geometry.
    """
    import xml.etree.ElementTree as ET

    model.frame_id(frame)  # a clear error for an unknown frame
    root = ET.parse(model.urdf_path).getroot()
    parent: dict[str, tuple[str, str]] = {}
    children: dict[str, list[str]] = {}
    for joint in root.iter("joint"):
        p, c = joint.find("parent"), joint.find("child")
        if p is None or c is None:
            continue
        parent[c.get("link", "")] = (p.get("link", ""), joint.get("type", ""))
        children.setdefault(p.get("link", ""), []).append(c.get("link", ""))
    with_geometry = {g.link for g in model.geometries}
    link = frame
    while link not in with_geometry and link in parent and parent[link][1] == "fixed":
        link = parent[link][0]
    if link not in with_geometry:
        return []
    below, stack = set(), [link]
    while stack:
        current = stack.pop()
        below.add(current)
        stack.extend(children.get(current, []))
    return [i for i, g in enumerate(model.geometries) if g.link in below]


def frame_box(model: RobotModel, q: np.ndarray, camera_pose: np.ndarray, K: np.ndarray, width: int, height: int,
              frame: str, geometries: list[int] | None = None, base_frame: str | None = None,
              half_size_m: float = 0.04) -> np.ndarray | None:
    """Image box [x0, y0, x1, y1] of the hand carrying ``frame`` at configuration ``q`` (None when out of view).

    The box bounds the projected vertices of ``geometries`` (default :func:`hand_geometries`), clipped to
    the image as object boxes are; a URDF without hand geometry gives the box of a cube of
    ``half_size_m`` around the frame. ``camera_pose`` is in ``base_frame`` (the URDF root if None).
    """
    if geometries is None:
        geometries = hand_geometries(model, frame)
    poses = model.link_poses(q)
    points = [model.geometries[i].vertices @ poses[i, :3, :3].T + poses[i, :3, 3] for i in geometries]
    if not points:
        T = model.frame_pose(q, frame)
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * half_size_m
        points = [corners + T[:3, 3]]
    world = np.concatenate(points)
    if base_frame is not None:
        base = np.linalg.inv(model.frame_pose(q, base_frame))
        world = world @ base[:3, :3].T + base[:3, 3]
    cam = to_camera(world, camera_pose)
    front = clip_near(cam)
    if len(front) == 0:
        return None
    uv = project(front, K)
    x0, y0 = uv.min(axis=0)
    x1, y1 = uv.max(axis=0)
    if x1 < 0 or y1 < 0 or x0 > width - 1 or y0 > height - 1:
        return None
    return np.array([max(x0, 0.0), max(y0, 0.0), min(x1, width - 1.0), min(y1, height - 1.0)])
