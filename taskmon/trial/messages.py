"""Conversions from ROS messages to trial signal values, shared by bag import and the live node.

:func:`taskmon.trial.bags.import_bag` (recorded bags) and :mod:`taskmon.ros2.live`
(live DDS topics) turn messages into the same values with these functions, so
a topic recorded and the same topic heard live give the same observations:

- :func:`resolve` follows a mapping's field path (``wrench_stamped.wrench``,
  ``data[0]``); a missing field raises :class:`FieldMissing` listing the fields
  that exist;
- :func:`stamp_of` picks a reading's time (nearest ``header.stamp`` on the
  field path, the receive time, or a field path to a time);
- :func:`image` decodes sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8,
  mono16) and CompressedImage to H x W x 3 RGB;
- :func:`boxes` reads vision_msgs/Detection2DArray object boxes,
  :func:`camera_pose` a Pose or Transform as a 4x4 matrix (:func:`pose_matrix`,
  :func:`matrix_pose` and :func:`box_center_size` are the way back, for the replayer);
- :func:`extractor` gives, per mapping section, the function from a message
  field to its value; :func:`gripper_state` maps raw gripper values to the
  native states; :class:`JointMerger` merges joint states split over
  messages (the latest value of every named joint).

Messages are whatever object has the fields (rosbags' dataclasses, the
cyclonedds IdlStructs of :mod:`taskmon.ros2.msgs`).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from taskmon.trial.mapping import GripperSource, JointSource, ObjectsSource, Source, WrenchSource

# -- field paths --------------------------------------------------------------------------------

_PART = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?")


def parts(path: str | None) -> list[tuple[str, int | None]]:
    if not path:
        return []
    out = []
    for part in path.split("."):
        m = _PART.fullmatch(part)
        assert m, part  # the mapping model's pattern guarantees it
        out.append((m.group(1), int(m.group(2)) if m.group(2) is not None else None))
    return out


def fields_of(obj: object) -> list[str]:
    if dataclasses.is_dataclass(obj):
        return [f.name for f in dataclasses.fields(obj) if not f.name.startswith("__")]
    return []


class FieldMissing(Exception):
    def __init__(self, message: str) -> None:
        super().__init__(message)


def resolve(obj: object, path: str | None, msgtype: str) -> object:
    """Follow a field path; a missing field raises FieldMissing listing the fields that exist."""
    done = ""
    for name, index in parts(path):
        if not hasattr(obj, name) or name.startswith("__"):
            kind = getattr(obj, "__msgtype__", type(obj).__name__)
            fields = fields_of(obj)
            listed = ", ".join(fields) if fields else "none (it is a plain value)"
            where = f"{msgtype}.{done} ({kind})" if done else msgtype
            raise FieldMissing(f"{where} has no field '{name}'; its fields are: {listed}")
        obj = getattr(obj, name)
        done += ("." if done else "") + name
        if index is not None:
            try:
                obj = obj[index]  # type: ignore[index]
            except (IndexError, TypeError, KeyError):
                raise FieldMissing(f"{msgtype}.{done} has no element [{index}]") from None
            done += f"[{index}]"
    return obj


def time_of(stamp: object) -> float | None:
    sec = getattr(stamp, "sec", getattr(stamp, "secs", None))
    nsec = getattr(stamp, "nanosec", getattr(stamp, "nsecs", None))
    if sec is None or nsec is None:
        return None
    t = float(sec) + float(nsec) * 1e-9
    return t if t > 0 else None


def stamp_of(msg: object, source: Source, bag_time: float, msgtype: str) -> float:
    if source.stamp == "bag":
        return bag_time
    if source.stamp != "header":
        t = time_of(resolve(msg, source.stamp, msgtype))
        if t is None:
            raise FieldMissing(f"{msgtype}.{source.stamp} is not a time (needs sec and nanosec)")
        return t
    parts = source.field.split(".") if source.field else []
    for n in range(len(parts), -1, -1):
        try:
            obj = resolve(msg, ".".join(parts[:n]) or None, msgtype)
        except FieldMissing:
            continue
        header = getattr(obj, "header", None)
        if header is not None:
            t = time_of(getattr(header, "stamp", None))
            if t is not None:
                return t
    return bag_time


# -- extracting signals ---------------------------------------------------------------------------


def number(value: object, what: str) -> float:
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise FieldMissing(f"{what} is not a number (got {type(value).__name__})") from None


def image(obj: object, msgtype: str) -> np.ndarray:
    import cv2

    data = np.frombuffer(bytes(getattr(obj, "data", b"")), dtype=np.uint8)
    if hasattr(obj, "encoding"):
        h, w, enc = int(obj.height), int(obj.width), str(obj.encoding).lower()  # type: ignore[attr-defined]
        step = int(getattr(obj, "step", 0)) or None
        channels = {"rgb8": 3, "bgr8": 3, "8uc3": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8uc1": 1,
                    "mono16": 2, "16uc1": 2}.get(enc)
        if channels is None:
            raise FieldMissing(f"{msgtype}: image encoding '{enc}' is not supported (rgb8, bgr8, rgba8, bgra8, "
                                f"mono8, mono16)")
        row = step or w * channels
        if len(data) < h * row or row < w * channels:
            raise FieldMissing(f"{msgtype}: image data has {len(data)} bytes, expected {h} rows of {row}")
        rows = data[: h * row].reshape(h, row)[:, : w * channels]
        if channels == 2:
            mono = rows.view(np.uint16 if not getattr(obj, "is_bigendian", 0) else ">u2").reshape(h, w)
            return np.repeat((mono >> 8).astype(np.uint8)[:, :, None], 3, axis=2)
        img = rows.reshape(h, w, channels)
        if channels == 1:
            return np.repeat(img, 3, axis=2)
        if enc.startswith("bgr") or enc == "8uc3":
            img = img[:, :, 2::-1] if channels == 4 else img[:, :, ::-1]
        return np.ascontiguousarray(img[:, :, :3])
    if hasattr(obj, "format"):
        decoded = cv2.imdecode(data, cv2.IMREAD_COLOR) if len(data) else None
        if decoded is None:
            raise FieldMissing(f"{msgtype}: cannot decode the compressed image ({obj.format})")
        return cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)
    raise FieldMissing(f"{msgtype}: the images field is neither a sensor_msgs/Image (height, width, encoding, "
                        f"data) nor a CompressedImage (format, data)")


def boxes(obj: object, msgtype: str, label: str = "class_id") -> dict[str, np.ndarray]:
    """A vision_msgs/Detection2DArray-like field -> {object name: [x0, y0, x1, y1]} (pixels).

    The name is the first result's ``hypothesis.class_id`` (``label='class_id'``) or the detection's
    ``id``; a name detected twice keeps its last box.
    """
    if not hasattr(obj, "detections"):
        raise FieldMissing(f"{msgtype}: the objects field is not a Detection2DArray (no 'detections'); its "
                           f"fields are: {', '.join(fields_of(obj)) or 'none'}")
    out: dict[str, np.ndarray] = {}
    for k, det in enumerate(obj.detections):  # type: ignore[attr-defined]
        if label == "id":
            name = str(resolve(det, "id", f"{msgtype}.detections[{k}]"))
        else:
            results = list(resolve(det, "results", f"{msgtype}.detections[{k}]"))  # type: ignore[call-overload]
            if not results:
                raise FieldMissing(f"{msgtype}.detections[{k}] has no results to name its object (label: class_id)")
            name = str(resolve(results[0], "hypothesis.class_id", f"{msgtype}.detections[{k}].results[0]"))
        where = f"{msgtype}.detections[{k}].bbox"
        box = resolve(det, "bbox", f"{msgtype}.detections[{k}]")
        cx = number(resolve(box, "center.position.x", where), f"{where}.center.position.x")
        cy = number(resolve(box, "center.position.y", where), f"{where}.center.position.y")
        sx = number(resolve(box, "size_x", where), f"{where}.size_x")
        sy = number(resolve(box, "size_y", where), f"{where}.size_y")
        out[name] = np.array([cx - sx / 2.0, cy - sy / 2.0, cx + sx / 2.0, cy + sy / 2.0], dtype=np.float64)
    return out


def box_center_size(box: Sequence[float]) -> tuple[float, float, float, float]:
    """[x0, y0, x1, y1] -> (center x, center y, size x, size y), as a BoundingBox2D holds it."""
    x0, y0, x1, y1 = (float(v) for v in box)
    return (x0 + x1) / 2.0, (y0 + y1) / 2.0, x1 - x0, y1 - y0


def pose_matrix(position: Sequence[float], quaternion: Sequence[float]) -> np.ndarray:
    """Position (x, y, z) and unit quaternion (x, y, z, w) -> 4x4 homogeneous transform."""
    x, y, z, w = (float(v) for v in quaternion)
    n = x * x + y * y + z * z + w * w
    if not n > 0 or not np.isfinite(n):
        raise FieldMissing(f"orientation ({x}, {y}, {z}, {w}) is not a rotation quaternion")
    s = 2.0 / n
    m = np.eye(4)
    m[:3, :3] = [[1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
                 [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
                 [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)]]
    m[:3, 3] = [float(v) for v in position]
    return m


def matrix_pose(matrix: np.ndarray) -> tuple[list[float], list[float]]:
    """4x4 homogeneous transform -> position (x, y, z) and unit quaternion (x, y, z, w)."""
    r = np.asarray(matrix, dtype=np.float64)[:3, :3]
    tr = float(np.trace(r))
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(max(1.0 + r[i, i] - r[j, j] - r[k, k], 1e-300))
        q = [0.0, 0.0, 0.0, (r[k, j] - r[j, k]) / s]
        q[i] = 0.25 * s
        q[j] = (r[j, i] + r[i, j]) / s
        q[k] = (r[k, i] + r[i, k]) / s
    return [float(v) for v in np.asarray(matrix)[:3, 3]], [float(v) for v in q]


def camera_pose(obj: object, msgtype: str) -> np.ndarray:
    """A geometry_msgs/Pose-like (position, orientation) or Transform-like (translation, rotation) field -> 4x4."""
    if hasattr(obj, "position") and hasattr(obj, "orientation"):
        p, q = obj.position, obj.orientation  # type: ignore[attr-defined]
    elif hasattr(obj, "translation") and hasattr(obj, "rotation"):
        p, q = obj.translation, obj.rotation  # type: ignore[attr-defined]
    else:
        raise FieldMissing(f"{msgtype}: the camera_pose field is neither a Pose (position, orientation) nor a "
                           f"Transform (translation, rotation); its fields are: {', '.join(fields_of(obj)) or 'none'}")
    xyz = [number(getattr(p, a, None), f"{msgtype}: camera_pose position.{a}") for a in "xyz"]
    quat = [number(getattr(q, a, None), f"{msgtype}: camera_pose orientation.{a}") for a in "xyzw"]
    try:
        return pose_matrix(xyz, quat)
    except FieldMissing as exc:
        raise FieldMissing(f"{msgtype}: camera_pose {exc}") from None


def extractor(section: str, source: Source) -> Callable[[object, str], Any]:
    if section == "objects":
        os_: ObjectsSource = source  # type: ignore[assignment]
        return lambda obj, t: boxes(obj, t, os_.label)
    if section == "camera_pose":
        return lambda obj, t: camera_pose(obj, t)
    if section == "images":
        return lambda obj, t: image(obj, t)
    if section == "action":
        return lambda obj, t: number(obj, f"{t}.{source.field}")
    if section == "wrench":
        ws: WrenchSource = source  # type: ignore[assignment]

        def wrench(obj: object, t: str) -> list[float]:
            out = []
            for part in (ws.force, ws.torque):
                vec = resolve(obj, part, f"{t}.{source.field or ''}")
                out += [number(getattr(vec, axis, None), f"{t}.{part}.{axis}") for axis in "xyz"]
            return out

        return wrench
    if section == "joints":
        js: JointSource = source  # type: ignore[assignment]

        def joints(obj: object, t: str) -> tuple[list[str], np.ndarray, np.ndarray | None, np.ndarray | None]:
            names = [str(n) for n in resolve(obj, js.name, t)]  # type: ignore[attr-defined]
            arrays = []
            for part in (js.position, js.velocity, js.effort):
                arr = None if part is None else np.asarray(resolve(obj, part, t), dtype=np.float64).reshape(-1)
                arrays.append(arr if arr is not None and len(arr) == len(names) else None)
            if arrays[0] is None:
                raise FieldMissing(f"{t}: {js.position} must have one value per name ({len(names)})")
            return names, arrays[0], arrays[1], arrays[2]

        return joints
    gs: GripperSource = source  # type: ignore[assignment]

    def gripper(obj: object, t: str) -> float | None:
        if gs.joint is None:
            return number(obj, f"{t}.{source.field}")
        names = [str(n) for n in getattr(obj, "name", [])]
        if not hasattr(obj, "position"):
            raise FieldMissing(f"{t}: gripper.joint needs a JointState field (name, position)")
        if gs.joint not in names:
            return None  # this message carries other joints
        return number(obj.position[names.index(gs.joint)], f"{t}.position")  # type: ignore[attr-defined]

    return gripper

def gripper_state(raw: np.ndarray, thresholds: tuple[float, float] | None, closed_when: str = "below") -> np.ndarray:
    """Raw gripper values -> +0.5 closed, 0 partially closed, -0.5 open (thesis section 5.2)."""
    raw = np.asarray(raw, dtype=np.float64)
    if thresholds is None:
        return raw
    low, high = thresholds
    state = np.zeros_like(raw)
    if closed_when == "below":
        state[raw < low] = 0.5
        state[raw > high] = -0.5
    else:
        state[raw > high] = 0.5
        state[raw < low] = -0.5
    return state


class JointMerger:
    """Joint states split over messages -> rows holding the latest value of every named joint.

    ``names``: the joints to keep, in order. :meth:`add` takes one message's
    (names, positions, velocities, efforts) and returns the merged
    (3, K) row (positions, velocities, efforts; NaN where never seen) once
    every joint has a position, else None. ``has_rate[k]`` turns False when a
    message naming a kept joint lacked velocities (k = 1) or efforts (k = 2).
    """

    def __init__(self, names: Sequence[str]) -> None:
        self.names = list(names)
        self.column = {n: k for k, n in enumerate(self.names)}
        self.latest = np.full((3, len(self.names)), np.nan)
        self.has_rate = [True, True, True]

    def add(self, msg_names: Sequence[str], pos: np.ndarray, vel: np.ndarray | None,
            eff: np.ndarray | None) -> np.ndarray | None:
        hit = False
        for k, arr in enumerate((pos, vel, eff)):
            if arr is None:
                if k and any(n in self.column for n in msg_names):
                    self.has_rate[k] = False
                continue
            for n, v in zip(msg_names, arr):
                if n in self.column:
                    self.latest[k, self.column[n]] = v
                    hit = True
        if hit and np.isfinite(self.latest[0]).all():
            return self.latest.copy()
        return None
