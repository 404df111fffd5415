"""``taskmon replay``: publish a recorded trial on ROS 2 topics over DDS, at its recorded speed.

A native trial (or a bag, read with its own mapping by
:func:`taskmon.trial.bags.import_bag` first) is published on the topics of a
topic mapping (the ``import-bag`` format): video as sensor_msgs/Image (rgb8)
or CompressedImage (png, lossless), joints as JointState, the wrench as
WrenchStamped, the gripper state and the action id as the mapping's
sections say, the object boxes (object_boxes.json) as one
vision_msgs/Detection2DArray per frame (the objects seen on it) and the
camera pose (camera_matrix.npy) as a PoseStamped (or TransformStamped) per frame. Each message is stamped ``base + t`` (``t`` the trial time,
``base`` a whole second of the wall clock when the replay starts), so a
live node subtracting its execution's first frame gets the trial's times
back. Messages go out in time order; at equal times the frame clock's
message goes last, so a frame's inputs are on the wire before it.

The bundled mappings ``taskmon_trial`` (video and sensors; the bundled
simulator's trials) and ``taskmon_trial_sensors`` (no video, the action
signal is the clock) are what ``taskmon live`` reads in docs/ros2.md.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from taskmon.errors import MappingError, TaskmonError
from taskmon.ros2.live import section_types, topic_types
from taskmon.trial.mapping import BagMapping, where
from taskmon.trial.messages import box_center_size, matrix_pose, parts
from taskmon.trial.trial import GRIPPER, JOINT_EFFORTS, JOINT_POSITIONS, JOINT_VELOCITIES, WRENCH, Trial

log = logging.getLogger(__name__)


@dataclass
class Event:
    time: float  # trial time (s)
    order: int  # at equal times: lower first (the clock's messages last)
    topic: str
    build: Callable[[float], Any]  # stamp (s) -> message


def load_source(path: str | Path, bag_mapping: str | None = None) -> Trial:
    """A native trial folder (any layout taskmon reads), or a bag read with ``bag_mapping``."""
    path = Path(path)
    if not path.exists():
        raise TaskmonError(f"{path}: no such trial or bag")
    from taskmon.trial.layouts import layout_of, load_trial

    if path.is_dir() and layout_of(path) is not None:
        return load_trial(path)
    if bag_mapping is None:
        raise TaskmonError(f"{path}: not a trial folder; to replay a bag give --bag-mapping (the mapping that "
                           f"reads it, e.g. birl_baxter)")
    from taskmon.trial.bags import import_bag, load_mapping

    return import_bag(path, load_mapping(bag_mapping)).trial


def _set(obj: Any, path: str | None, value: Any) -> Any:
    """Put ``value`` at the field path inside ``obj`` (the message itself when ``path`` is None)."""
    if not path:
        return value
    chain = parts(path)
    target = obj
    for name, index in chain[:-1]:
        target = getattr(target, name)
        if index is not None:
            target = target[index]
    name, index = chain[-1]
    current = getattr(target, name)
    if isinstance(current, str) and not isinstance(value, str):
        value = str(int(value)) if float(value).is_integer() else str(value)
    if index is not None:
        current[index] = value
    else:
        setattr(target, name, value)
    return obj


def _stamp_message(msg: Any, stamp_field: str, field_path: str | None, t: Any) -> None:
    if stamp_field == "bag":
        return
    if stamp_field != "header":
        _set(msg, stamp_field, t)
        return
    chain = (field_path or "").split(".") if field_path else []
    for n in range(len(chain), -1, -1):  # the nearest header on the field path, as the reader looks
        obj = msg
        try:
            for part in chain[:n]:
                obj = getattr(obj, part)
        except AttributeError:
            continue
        if hasattr(obj, "header"):
            obj.header.stamp = t
            return


def _check(mapping: BagMapping) -> None:
    topics = [s.topic for s in mapping.sections().values()]
    for name, source in mapping.sections().items():
        if topics.count(source.topic) > 1:
            raise MappingError(f"{where(mapping, (name, 'topic'))}: replay publishes one signal per topic; topic "
                               f"{source.topic} carries several sections")
    g = mapping.gripper
    if g is not None and g.thresholds is not None:
        raise MappingError(f"{where(mapping, ('gripper', 'thresholds'))}: replay publishes gripper states (-0.5 open, "
                           f"0 partial, +0.5 closed); use a mapping without thresholds (e.g. taskmon_trial)")


def events(trial: Trial, mapping: BagMapping) -> list[Event]:
    """The messages of a trial under ``mapping``, in the order they go out."""
    from taskmon.ros2 import msgs

    _check(mapping)
    types = section_types(mapping)
    topic_types(mapping)
    clock = mapping.clock_section()
    out: list[Event] = []
    sections = mapping.sections()

    def add(name: str, t: float, make: Callable[[Any], Any]) -> None:
        source = sections[name]
        cls = msgs.message_type(types[name], f"section {name}")

        def build(stamp: float, cls: Any = cls, make: Callable[[Any], Any] = make, source: Any = source) -> Any:
            msg = cls()
            msg = _set(msg, source.field, make(_get(msg, source.field)))
            _stamp_message(msg, source.stamp, source.field, msgs.stamp(stamp))
            return msg

        out.append(Event(float(t), 1 if name == clock else 0, source.topic, build))

    if "images" in sections:
        if types["images"] not in ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"):
            raise MappingError(f"{where(mapping, ('images', 'type'))}: replay publishes images as "
                               f"sensor_msgs/msg/Image or sensor_msgs/msg/CompressedImage, not {types['images']}")
        if trial.frames is None:
            raise TaskmonError(f"trial {trial.name} has no video, but the mapping has an images section; use a "
                               f"mapping without one (taskmon_trial_sensors)")
        compressed = types["images"].endswith("CompressedImage")
        for i, t in enumerate(trial.frame_times):
            out.append(_image_event(trial, i, float(t), sections["images"], compressed, clock == "images"))
    if "joints" in sections:
        pos = trial.streams.get(JOINT_POSITIONS)
        if pos is None:
            raise TaskmonError(f"trial {trial.name} has no joint positions for the mapping's joints section")
        vel, eff = trial.streams.get(JOINT_VELOCITIES), trial.streams.get(JOINT_EFFORTS)
        names = list(pos.names or trial.joint_names)
        for k, t in enumerate(pos.times):
            def joints(js: Any, k: int = k) -> Any:
                js.name = names
                js.position = [float(v) for v in pos.values[k]]
                js.velocity = _same_row(vel, pos, k)
                js.effort = _same_row(eff, pos, k)
                return js

            add("joints", t, joints)
    if "wrench" in sections:
        w = trial.streams.get(WRENCH)
        if w is None:
            raise TaskmonError(f"trial {trial.name} has no wrench for the mapping's wrench section")
        ws = sections["wrench"]
        for k, t in enumerate(w.times):
            def wrench(obj: Any, k: int = k) -> Any:
                row = [float(v) for v in w.values[k]]
                for part, values in ((ws.force, row[:3]), (ws.torque, row[3:])):  # type: ignore[attr-defined]
                    vec = _get(obj, part)
                    vec.x, vec.y, vec.z = values
                return obj

            add("wrench", t, wrench)
    if "gripper" in sections:
        g = trial.streams.get(GRIPPER)
        if g is None:
            raise TaskmonError(f"trial {trial.name} has no gripper stream for the mapping's gripper section")
        joint = sections["gripper"].joint  # type: ignore[attr-defined]
        for k, t in enumerate(g.times):
            value = float(np.asarray(g.values[k]).reshape(-1)[0])

            def gripper(obj: Any, value: float = value) -> Any:
                if joint:
                    obj.name, obj.position = [joint], [value]
                    return obj
                return value

            add("gripper", t, gripper)
    if "objects" in sections and not trial.object_boxes:
        log.warning("trial %s has no object boxes (object_boxes.json): nothing published on %s", trial.name,
                    sections["objects"].topic)
    elif "objects" in sections:
        label = sections["objects"].label  # type: ignore[attr-defined]
        for i, t in enumerate(trial.frame_times):
            seen = {name: b[i] for name, b in trial.object_boxes.items() if np.isfinite(b[i]).all()}
            add("objects", t, lambda obj, seen=seen: _detections(obj, seen, label))
    if "camera_pose" in sections and trial.camera_poses is None:
        log.warning("trial %s has no camera poses (camera_matrix.npy): nothing published on %s", trial.name,
                    sections["camera_pose"].topic)
    elif "camera_pose" in sections:
        for i, t in enumerate(trial.frame_times):
            add("camera_pose", t, lambda obj, m=trial.camera_poses[i]: _pose(obj, m))
    if "action" in sections:
        if trial.actions is None:
            raise TaskmonError(f"trial {trial.name} has no action timeline for the mapping's action section")
        for i, t in enumerate(trial.frame_times):
            add("action", t, lambda _obj, a=int(trial.actions[i]): a)
    out.sort(key=lambda e: (e.time, e.order))
    return out


def _detections(obj: Any, seen: dict[str, np.ndarray], label: str) -> Any:
    """Fill a Detection2DArray with one detection per object seen on the frame (unseen ones are left out)."""
    from taskmon.ros2 import msgs

    if not hasattr(obj, "detections"):
        raise TaskmonError("replay publishes object boxes as vision_msgs/msg/Detection2DArray (the objects section's "
                           "field must be one)")
    out = []
    for name, box in seen.items():
        cx, cy, sx, sy = box_center_size(box)
        bbox = msgs.BoundingBox2D(center=msgs.Pose2D(position=msgs.Point2D(x=cx, y=cy)), size_x=sx, size_y=sy)
        hypothesis = msgs.ObjectHypothesisWithPose(hypothesis=msgs.ObjectHypothesis(class_id=name, score=1.0))
        out.append(msgs.Detection2D(header=msgs.Header(frame_id="camera"), results=[hypothesis], bbox=bbox, id=name))
    obj.detections = out
    return obj


def _pose(obj: Any, matrix: np.ndarray) -> Any:
    """Fill a Pose (position, orientation) or Transform (translation, rotation) with a 4x4 camera pose."""
    xyz, quat = matrix_pose(matrix)
    if hasattr(obj, "position"):
        p, q = obj.position, obj.orientation
    elif hasattr(obj, "translation"):
        p, q = obj.translation, obj.rotation
    else:
        raise TaskmonError("replay publishes the camera pose into a geometry_msgs Pose or Transform field (e.g. "
                           "PoseStamped field pose, TransformStamped field transform)")
    p.x, p.y, p.z = xyz
    q.x, q.y, q.z, q.w = quat
    return obj


def _get(obj: Any, path: str | None) -> Any:
    if not path:
        return obj
    for name, index in parts(path):
        obj = getattr(obj, name)
        if index is not None:
            obj = obj[index]
    return obj


def _same_row(stream: Any, pos: Any, k: int) -> list[float]:
    if stream is None or len(stream.times) != len(pos.times) or not np.array_equal(stream.times, pos.times):
        return []
    return [float(v) for v in stream.values[k]]


def _image_event(trial: Trial, i: int, t: float, source: Any, compressed: bool, is_clock: bool) -> Event:
    from taskmon.ros2 import msgs

    def build(stamp: float) -> Any:
        import cv2

        frame = np.ascontiguousarray(trial.frames[i])  # type: ignore[index]
        header = msgs.Header(stamp=msgs.stamp(stamp), frame_id="camera")
        if compressed:
            ok, data = cv2.imencode(".png", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
            if not ok:
                raise TaskmonError(f"trial {trial.name}: cannot encode frame {i} as png")
            img: Any = msgs.CompressedImage(header=header, format="png", data=data.tobytes())
        else:
            h, w = frame.shape[:2]
            img = msgs.Image(header=header, height=h, width=w, encoding="rgb8", is_bigendian=0, step=w * 3,
                             data=frame.tobytes())
        if source.field:
            raise TaskmonError("replay publishes images as whole messages; give the images section no field")
        return img

    return Event(t, 1 if is_clock else 0, source.topic, build)


class Replayer:
    """Publishes :func:`events` of a trial in real time (``rate`` times faster), ``loop`` for ever."""

    def __init__(self, trial: Trial, mapping: BagMapping, *, domain: int | None = None, rate: float = 1.0,
                 loop: bool = False, wait_s: float = 10.0) -> None:
        from taskmon.ros2 import msgs
        from taskmon.ros2.dds import Participant

        if not rate > 0 or not math.isfinite(rate):
            raise TaskmonError(f"--rate: expected a positive number, got {rate}")
        self.trial = trial
        self.mapping = mapping
        self.rate = float(rate)
        self.loop = loop
        self.wait_s = float(wait_s)
        self.events = events(trial, mapping)
        if not self.events:
            raise TaskmonError(f"trial {trial.name}: nothing to publish under this mapping")
        self.participant = Participant(domain)
        self.writers = {topic: self.participant.writer(topic, msgs.message_type(msgtype), depth=200)
                        for topic, msgtype in topic_types(mapping).items()}
        self._stop = threading.Event()
        self.published = 0
        self.on_publish: Callable[[Event, float, float], None] | None = None  # (event, stamp, wall time)

    def stop(self) -> None:
        self._stop.set()

    def run(self) -> int:
        """Publish (every loop); returns the number of messages sent."""
        from taskmon.ros2.dds import wait_for_subscribers

        if not wait_for_subscribers(list(self.writers.values()), self.wait_s):
            missing = [t for t, w in self.writers.items() if not w.get_matched_subscriptions()]
            log.warning("no subscriber on %s after %.0f s; publishing anyway", ", ".join(missing), self.wait_s)
        t0 = self.events[0].time
        duration = self.events[-1].time - t0
        base = float(math.ceil(time.time()))
        while not self._stop.is_set():
            start = time.monotonic()
            for event in self.events:
                due = start + (event.time - t0) / self.rate
                while not self._stop.is_set():
                    left = due - time.monotonic()
                    if left <= 0:
                        break
                    self._stop.wait(min(left, 0.05))
                if self._stop.is_set():
                    break
                stamp = base + event.time - t0
                self.writers[event.topic].write(event.build(stamp))
                self.published += 1
                if self.on_publish is not None:
                    self.on_publish(event, stamp, time.time())
            if not self.loop:
                break
            base += math.ceil(duration + 1.0)
        time.sleep(0.2)  # reliable writers: let the last messages go out before the participant closes
        return self.published
