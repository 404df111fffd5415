"""Convert a ROS 1 or ROS 2 bag into a native trial, guided by a topic mapping YAML.

The mapping format is :mod:`taskmon.trial.mapping`; the message conversions are
:mod:`taskmon.trial.messages`, which the live node (:mod:`taskmon.ros2`) uses too.

A bag knows topics and message types, not what a trial needs. The mapping
says which topic and field give the camera images, the joint states, the
wrench, the gripper and the current action; :func:`import_bag` reads the bag
once and builds a :class:`~taskmon.trial.Trial`, which
:func:`~taskmon.trial.native.write_trial` then writes.

Decisions worth knowing:

- Custom message types are registered from the definitions embedded in the
  bag (``connection.msgdef``): ROS 1 bags always carry them, ROS 2 bags
  recorded by recent ``rosbag2`` too. Standard types of the bag's ROS version
  are registered first, so a bag without embedded definitions still reads.
- Timestamps: ``stamp: header`` (default) takes the nearest ``header.stamp``
  on the field path (``wrench_stamped.wrench`` -> ``wrench_stamped.header``,
  then the message's own header); a zero stamp or no header falls back to the
  bag's receive time. ``stamp: bag`` always uses the receive time, or give a
  field path to a time.
- Readings are sorted by time and readings with a repeated timestamp keep
  only the last one: a publisher that re-sends the latest reading (the BIRL
  bags embed the latest wrench and joint state in every message) would
  otherwise inflate a stream's rate. The frame clock must be strictly
  increasing anyway.
- Trial times are seconds from the first frame; the bag time of that frame
  is kept as ``time_origin`` (``source.json`` of an imported trial).
- The frame clock is the images' times; a bag without images (or
  ``clock: action``) ticks on the times of the action signal (or of the
  joints, or the wrench).
- Joint states may arrive split over messages with different joint names
  (Baxter publishes the arm joints and each finger separately): each row of
  the joint stream holds the latest value of every named joint, starting
  once every joint has been seen.
- The gripper and the action signal are resampled on the frame clock (latest
  reading at or before each frame); frames before the first reading take the
  first reading, since the native format has no "unknown" for them.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from taskmon.errors import MappingError, TaskmonError, TrialError
from taskmon.trial.mapping import (  # noqa: F401  (re-exported: the mapping format lived here first)
    FIELD_PATH,
    ActionSource,
    BagMapping,
    GripperSource,
    ImageSource,
    JointSource,
    Source,
    WrenchSource,
    bundled_mappings_dir,
    load_mapping,
    parse_mapping,
    where,
)
from taskmon.trial.messages import (  # noqa: F401  (gripper_state re-exported)
    FieldMissing,
    JointMerger,
    extractor,
    gripper_state,
    resolve,
    stamp_of,
)
from taskmon.trial.trial import (
    GRIPPER,
    JOINT_EFFORTS,
    JOINT_POSITIONS,
    JOINT_VELOCITIES,
    WRENCH,
    WRENCH_AXES,
    FrameSource,
    Labels,
    Stream,
    Trial,
    resample_latest,
)

# -- reading bags -------------------------------------------------------------------------------


@dataclass
class _Bag:
    """An open bag: its connections, a type store with the bag's types, and a message iterator."""

    path: Path
    is_ros2: bool
    reader: Any
    typestore: Any

    @property
    def topics(self) -> dict[str, str]:
        return {c.topic: c.msgtype for c in self.reader.connections}

    def deserialize(self, raw: bytes, msgtype: str) -> object:
        if self.is_ros2:
            return self.typestore.deserialize_cdr(raw, msgtype)
        return self.typestore.deserialize_ros1(raw, msgtype)


def _rosbags() -> Any:
    try:
        import rosbags  # noqa: F401
    except ImportError:
        raise TaskmonError("reading ROS bags needs the optional 'rosbags' package: "
                           "pip install 'taskmon[bags]'") from None
    import rosbags.rosbag1
    import rosbags.rosbag2
    import rosbags.typesys

    return rosbags


def _bag_types(connections: Iterable[Any], is_ros2: bool) -> Any:
    """A type store with the standard types of the bag's ROS version plus every embedded definition."""
    rb = _rosbags()
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

    typestore = get_typestore(Stores.LATEST if is_ros2 else Stores.ROS1_NOETIC)
    types: dict = {}
    for c in connections:
        msgdef = getattr(c, "msgdef", None)
        if msgdef is None or msgdef.format == MessageDefinitionFormat.NONE or not msgdef.data:
            continue
        try:
            if msgdef.format == MessageDefinitionFormat.MSG:
                types.update(get_types_from_msg(msgdef.data, c.msgtype))
            else:
                sep = "=" * 80 + "\n"
                if msgdef.data.startswith(f"{sep}IDL: "):
                    for part in msgdef.data.split(sep)[1:]:
                        types.update(get_types_from_idl(part.split("\n", 1)[1]))
                else:
                    types.update(get_types_from_idl(msgdef.data))
        except rb.typesys.TypesysError as exc:
            raise TrialError(f"topic {c.topic}: cannot parse the message definition of {c.msgtype} embedded "
                             f"in the bag ({exc})") from None
    # Embedded definitions win over the bundled ones: they are what the bag was written with.
    try:
        typestore.register(types)
    except rb.typesys.TypesysError:
        # A standard type redefined differently: start from an empty store with only the bag's types.
        typestore = get_typestore(Stores.EMPTY)
        typestore.register(types)
    return typestore


def open_bag(path: Path) -> _Bag:
    rb = _rosbags()
    path = Path(path)
    if not path.exists():
        raise TrialError(f"{path}: no such bag")
    is_ros2 = path.is_dir() or path.suffix in (".db3", ".mcap")
    bag_path = path.parent if path.is_file() and is_ros2 else path
    try:
        reader = rb.rosbag2.Reader(bag_path) if is_ros2 else rb.rosbag1.Reader(bag_path)
        reader.open()
    except (rb.rosbag1.ReaderError, rb.rosbag2.ReaderError, OSError, KeyError, ValueError, IndexError,
            struct.error, AssertionError) as exc:
        # rosbags checks some record layouts with bare asserts: a damaged bag is a bag we cannot read
        raise TrialError(f"{path}: cannot read the bag ({exc or type(exc).__name__})") from None
    return _Bag(path, is_ros2, reader, _bag_types(reader.connections, is_ros2))


@dataclass
class _Series:
    """Readings of one section: times and whatever value the extractor returned."""

    times: list[float] = field(default_factory=list)
    values: list[Any] = field(default_factory=list)



def _order(times: list[float]) -> np.ndarray:
    """Indices sorting readings by time, keeping the last reading of a repeated timestamp."""
    t = np.asarray(times, dtype=np.float64)
    idx = np.argsort(t, kind="stable")
    keep = np.ones(len(idx), dtype=bool)
    keep[:-1] = np.diff(t[idx]) > 0
    return idx[keep]


def _fill_leading(values: np.ndarray) -> np.ndarray:
    """Frames before a signal's first reading take that first reading."""
    values = values.copy()
    finite = np.flatnonzero(np.isfinite(values.reshape(len(values), -1)).all(axis=1))
    if len(finite):
        values[: finite[0]] = values[finite[0]]
    return values



@dataclass
class ImportResult:
    trial: Trial
    topics: dict[str, str]
    notes: list[str]
    time_origin: float = 0.0  # bag time (s) of the first frame; trial times are relative to it


def import_bag(bag_path: str | Path, mapping: BagMapping, outcome: int | None = None,
               task: str | None = None) -> ImportResult:
    """Read a bag into a Trial following ``mapping``; MappingError names what the bag lacks."""
    bag_path = Path(bag_path)
    bag = open_bag(bag_path)
    try:
        return _import(bag, mapping, outcome, task)
    finally:
        bag.reader.close()


def _import(bag: _Bag, mapping: BagMapping, outcome: int | None, task: str | None) -> ImportResult:
    topics = bag.topics
    sections = mapping.sections()
    for name, source in sections.items():
        if source.topic not in topics:
            listed = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"
            raise MappingError(f"{where(mapping, (name, 'topic'))}: the bag {bag.path} has no topic "
                               f"'{source.topic}'; its topics are: {listed}")
    by_topic: dict[str, list[str]] = {}
    for name, source in sections.items():
        by_topic.setdefault(source.topic, []).append(name)
    extract = {name: extractor(name, source) for name, source in sections.items()}
    series = {name: _Series() for name in sections}
    connections = [c for c in bag.reader.connections if c.topic in by_topic]
    counts = dict.fromkeys(by_topic, 0)
    try:
        for connection, timestamp, raw in bag.reader.messages(connections=connections):
            try:
                msg = bag.deserialize(raw, connection.msgtype)
            except Exception as exc:  # rosbags raises assorted errors on corrupt data  # noqa: BLE001
                raise TrialError(f"{bag.path}: cannot decode a {connection.msgtype} message on {connection.topic} "
                                 f"at index {counts[connection.topic]} ({type(exc).__name__}: {exc})") from None
            counts[connection.topic] += 1
            bag_time = timestamp * 1e-9
            for name in by_topic[connection.topic]:
                source = sections[name]
                try:
                    value = extract[name](resolve(msg, source.field, connection.msgtype), connection.msgtype)
                    if value is None:
                        continue
                    t = stamp_of(msg, source, bag_time, connection.msgtype)
                except FieldMissing as exc:
                    raise MappingError(f"{where(mapping, (name, 'field'))}: {exc}") from None
                series[name].times.append(t)
                series[name].values.append(value)
    except (MappingError, TrialError):
        raise
    except Exception as exc:  # noqa: BLE001  - a truncated or corrupt bag
        raise TrialError(f"{bag.path}: cannot read the bag's messages ({type(exc).__name__}: {exc})") from None

    notes: list[str] = []
    for name, s in series.items():
        if not s.times:
            raise MappingError(f"{where(mapping, (name,))}: no readings on topic {sections[name].topic} "
                               f"({counts[sections[name].topic]} messages)")
        kept = len(_order(s.times))
        if kept < len(s.times):
            notes.append(f"{name}: {len(s.times) - kept} of {len(s.times)} readings on {sections[name].topic} "
                         f"repeat an earlier timestamp; kept the last of each")

    clock = mapping.clock_section()
    order = _order(series[clock].times)
    frame_times = np.asarray(series[clock].times, dtype=np.float64)[order]
    frames = None
    if "images" in series:
        img = series["images"]
        img_order = _order(img.times)
        img_times = np.asarray(img.times)[img_order]
        chosen = [img.values[i] for i in img_order]
        if clock != "images":  # a frame per clock tick: the latest image at or before it
            idx = np.clip(np.searchsorted(img_times, frame_times, side="right") - 1, 0, len(chosen) - 1)
            chosen = [chosen[i] for i in idx]
        shapes = {c.shape for c in chosen}
        if len(shapes) > 1:
            raise TrialError(f"{bag.path}: images on {sections['images'].topic} change size ({sorted(shapes)})")
        frames = FrameSource.from_array(np.stack(chosen), describe=f"{bag.path}:{sections['images'].topic}")

    streams: dict[str, Stream] = {}
    joint_names: tuple[str, ...] = ()
    if "joints" in series:
        joint_names, joint_streams = _joint_streams(series["joints"], mapping.joints, mapping)  # type: ignore[arg-type]
        streams.update(joint_streams)
    if "wrench" in series:
        o = _order(series["wrench"].times)
        streams[WRENCH] = Stream(np.asarray(series["wrench"].times)[o],
                                 np.asarray(series["wrench"].values, dtype=np.float64)[o], WRENCH_AXES)
    if "gripper" in series:
        g = mapping.gripper
        assert g is not None
        o = _order(series["gripper"].times)
        raw = np.asarray(series["gripper"].values, dtype=np.float64)[o]
        state = gripper_state(raw, g.thresholds, g.closed_when)
        per_frame = _fill_leading(resample_latest(np.asarray(series["gripper"].times)[o], state, frame_times))
        streams[GRIPPER] = Stream(frame_times, per_frame)
    actions = None
    if "action" in series:
        o = _order(series["action"].times)
        values = np.asarray(series["action"].values, dtype=np.float64)[o]
        per_frame = _fill_leading(resample_latest(np.asarray(series["action"].times)[o], values, frame_times))
        actions = np.rint(per_frame).astype(np.int64)
    object_boxes, camera_poses = _boxes_and_poses(series, mapping, frame_times)

    # Times start at the first frame: reports then read "12.3 s into the trial", not a Unix time.
    origin = float(frame_times[0])
    frame_times = frame_times - origin
    for stream in streams.values():
        stream.times = stream.times - origin
    labels = Labels(outcome=outcome)
    trial = Trial(name=bag.path.stem, frame_times=frame_times, frames=frames, streams=streams,
                  joint_names=joint_names, actions=actions, labels=labels, task=task or mapping.task,
                  robot=mapping.robot, path=bag.path, object_boxes=object_boxes, camera_poses=camera_poses)
    return ImportResult(trial=trial, topics=topics, notes=notes, time_origin=origin)


def _boxes_and_poses(series: dict[str, _Series], mapping: BagMapping,
                     frame_times: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
    """Per frame, the latest object boxes and camera pose at or before it (NaN boxes before the first
    message and for objects it leaves out, as the live node has them; the first pose before the first)."""
    boxes: dict[str, np.ndarray] = {}
    if "objects" in series:
        s = series["objects"]
        o = _order(s.times)
        times = np.asarray(s.times)[o]
        values = [s.values[i] for i in o]
        names = list(mapping.objects.names or []) if mapping.objects is not None else []
        names += [n for v in values for n in v if n not in names]
        idx = np.searchsorted(times, frame_times, side="right") - 1
        for name in names:
            arr = np.full((len(frame_times), 4), np.nan)
            for f, i in enumerate(idx):
                if i >= 0 and name in values[i]:
                    arr[f] = values[i][name]
            boxes[name] = arr
    poses = None
    if "camera_pose" in series:
        s = series["camera_pose"]
        o = _order(s.times)
        times = np.asarray(s.times)[o]
        idx = np.clip(np.searchsorted(times, frame_times, side="right") - 1, 0, len(o) - 1)
        poses = np.stack([s.values[o[i]] for i in idx])
    return boxes, poses


def _joint_streams(s: _Series, source: JointSource, mapping: BagMapping) -> tuple[tuple[str, ...], dict[str, Stream]]:
    order = _order_all(s.times)
    if source.joints is not None:
        names = list(source.joints)
    else:
        names = []
        for i in order:
            names += [n for n in s.values[i][0] if n not in names]
    seen_any = {n for i in order for n in s.values[i][0]}
    missing = [n for n in names if n not in seen_any]
    if missing:
        listed = ", ".join(sorted(seen_any))
        raise MappingError(f"{where(mapping, ('joints', 'joints'))}: joints {missing} never appear on "
                           f"{source.topic}; the joints there are: {listed}")
    merger = JointMerger(names)
    times: list[float] = []
    rows: list[np.ndarray] = []
    for i in order:
        row = merger.add(*s.values[i])
        if row is not None:
            times.append(s.times[i])
            rows.append(row)
    has_rate = merger.has_rate
    has_rate[1] = has_rate[1] and source.velocity is not None
    has_rate[2] = has_rate[2] and source.effort is not None
    if not rows:
        raise MappingError(f"{where(mapping, ('joints',))}: no message on {source.topic} gives positions of "
                           f"all of {names}")
    keep = _order(times)
    t = np.asarray(times)[keep]
    stacked = np.stack(rows)[keep]
    out = {JOINT_POSITIONS: Stream(t, stacked[:, 0], tuple(names))}
    for k, key in ((1, JOINT_VELOCITIES), (2, JOINT_EFFORTS)):
        if has_rate[k] and np.isfinite(stacked[:, k]).all():
            out[key] = Stream(t, stacked[:, k], tuple(names))
    return tuple(names), out


def _order_all(times: list[float]) -> np.ndarray:
    """Indices sorting by time, keeping every reading (joint messages with equal stamps carry other joints)."""
    return np.argsort(np.asarray(times, dtype=np.float64), kind="stable")
