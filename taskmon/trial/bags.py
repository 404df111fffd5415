"""Convert a ROS 1 or ROS 2 bag into a native trial, guided by a topic mapping YAML.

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

import dataclasses
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from taskmon.errors import MappingError, TaskmonError, TrialError
from taskmon.task.loading import format_path, parse_positioned, read_yaml_text, yaml_limits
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

FIELD_PATH = r"^[A-Za-z_][A-Za-z0-9_]*(\[\d+\])?(\.[A-Za-z_][A-Za-z0-9_]*(\[\d+\])?)*$"
FieldPath = Field(pattern=FIELD_PATH, description="Dotted path inside the message, e.g. wrench_stamped.wrench "
                  "or data[0].")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Source(_Strict):
    """Where one signal comes from: a topic, a field path inside its messages, and its timestamps."""

    topic: str = Field(min_length=1)
    field: str | None = Field(default=None, pattern=FIELD_PATH,
                              description="Path inside the message (omit for the whole message).")
    stamp: str = Field(default="header", pattern=r"^(header|bag|" + FIELD_PATH[1:-1] + ")$",
                       description="'header': nearest header.stamp on the field path; 'bag': receive time; "
                       "or a field path to a time.")


class ImageSource(Source):
    """sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8, mono16) or sensor_msgs/CompressedImage."""


class JointSource(Source):
    """A sensor_msgs/JointState-like field: parallel arrays of names, positions, velocities, efforts."""

    joints: list[str] | None = Field(default=None, min_length=1,
                                     description="Joints to keep, in this order (default: every joint seen).")
    name: str = Field(default="name", pattern=FIELD_PATH)
    position: str = Field(default="position", pattern=FIELD_PATH)
    velocity: str | None = Field(default="velocity", pattern=FIELD_PATH)
    effort: str | None = Field(default="effort", pattern=FIELD_PATH)


class WrenchSource(Source):
    """A geometry_msgs/Wrench-like field: ``force`` and ``torque`` sub-fields with x, y, z."""

    force: str = Field(default="force", pattern=FIELD_PATH)
    torque: str = Field(default="torque", pattern=FIELD_PATH)


class GripperSource(Source):
    """The gripper state, from a joint of a JointState field or from a numeric field.

    With ``thresholds: [closed_below, open_above]`` the raw value maps to the
    native gripper state: +0.5 closed, 0 partially closed, -0.5 open (thesis
    section 5.2). ``closed_when: above`` for grippers whose value grows as
    they close. Without thresholds the value is taken as the state itself.
    """

    joint: str | None = Field(default=None, description="Joint name when the field is a JointState.")
    thresholds: tuple[float, float] | None = None
    closed_when: Literal["below", "above"] = "below"


class ActionSource(Source):
    """The current action id (the task YAML's action ids), e.g. /tag_multimodal field tag."""

    field: str = Field(pattern=FIELD_PATH)


class BagMapping(_Strict):
    """Which topics and fields of a bag make up a trial."""

    schema_version: Literal[1] = 1
    description: str | None = None
    task: str | None = Field(default=None, description="Task written to task_info.json (a bundled task name).")
    robot: str | None = None
    clock: Literal["images", "action", "joints", "wrench"] | None = Field(
        default=None, description="Whose times become the frame times (default: images, else action, joints, "
        "wrench).")
    images: ImageSource | None = None
    joints: JointSource | None = None
    wrench: WrenchSource | None = None
    gripper: GripperSource | None = None
    action: ActionSource | None = None

    def sections(self) -> dict[str, Source]:
        return {name: getattr(self, name) for name in ("images", "joints", "wrench", "gripper", "action")
                if getattr(self, name) is not None}

    def clock_section(self) -> str:
        if self.clock:
            return self.clock
        for name in ("images", "action", "joints", "wrench"):
            if getattr(self, name) is not None:
                return name
        return "images"


def _check_mapping(mapping: BagMapping) -> list[tuple[tuple[Any, ...], str]]:
    found: list[tuple[tuple[Any, ...], str]] = []
    if not mapping.sections():
        found.append(((), "the mapping names no signal; give at least one of images, joints, wrench, gripper, "
                      "action"))
    elif getattr(mapping, mapping.clock_section()) is None or mapping.clock_section() == "gripper":
        found.append((("clock",), f"clock {mapping.clock!r} names a section the mapping does not have"))
    g = mapping.gripper
    if g is not None and g.thresholds is not None and g.thresholds[0] > g.thresholds[1]:
        found.append((("gripper", "thresholds"), f"closed_below ({g.thresholds[0]}) must not exceed open_above "
                      f"({g.thresholds[1]})"))
    j = mapping.joints
    if j is not None and j.joints is not None and len(set(j.joints)) != len(j.joints):
        found.append((("joints", "joints"), "joint names must be unique"))
    return found


def parse_mapping(text: str, file: str = "<string>", max_aliases: int | None = None,
                  max_bytes: int | None = None) -> BagMapping:
    """Parse a mapping YAML; :class:`MappingError` at ``file:line:col`` for every problem.

    ``max_aliases`` / ``max_bytes``: see :func:`taskmon.task.loading.yaml_limits`.
    """
    mapping, locate = parse_positioned(text, file, BagMapping, MappingError, "bag mapping", _check_mapping,
                                       yaml_limits(max_aliases, max_bytes))
    mapping._file = file  # type: ignore[attr-defined]
    mapping._locate = locate  # type: ignore[attr-defined]
    return mapping


def bundled_mappings_dir() -> Path:
    import taskmon_tasks.bag_mappings

    return Path(taskmon_tasks.bag_mappings.__file__).parent


def load_mapping(path: str | Path, max_aliases: int | None = None, max_bytes: int | None = None) -> BagMapping:
    """Load a mapping file, or a bundled one by name (``birl_baxter``); limits as for :func:`parse_mapping`."""
    candidate = Path(path)
    if not candidate.exists() and candidate.suffix not in (".yaml", ".yml") and "/" not in str(path):
        bundled = bundled_mappings_dir() / f"{path}.yaml"
        if bundled.exists():
            candidate = bundled
        else:
            names = ", ".join(sorted(p.stem for p in bundled_mappings_dir().glob("*.yaml")))
            raise MappingError(f"{path}: no such mapping file, and no bundled mapping of that name "
                               f"(bundled: {names})")
    limits = yaml_limits(max_aliases, max_bytes)
    text = read_yaml_text(candidate, MappingError, limits, shown=str(path))
    return parse_mapping(text, file=str(path), max_aliases=limits.max_aliases, max_bytes=limits.max_bytes)


def _where(mapping: BagMapping, path: tuple[Any, ...]) -> str:
    file = getattr(mapping, "_file", None)
    locate = getattr(mapping, "_locate", None)
    at = locate(path) if locate else None
    prefix = file or "mapping"
    if at:
        prefix += f":{at[0]}:{at[1]}"
    return f"{prefix}: {format_path(path)}"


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
    except (rb.rosbag1.ReaderError, rb.rosbag2.ReaderError, OSError, KeyError, ValueError) as exc:
        raise TrialError(f"{path}: cannot read the bag ({exc})") from None
    return _Bag(path, is_ros2, reader, _bag_types(reader.connections, is_ros2))


# -- field paths --------------------------------------------------------------------------------

_PART = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?")


def _parts(path: str | None) -> list[tuple[str, int | None]]:
    if not path:
        return []
    out = []
    for part in path.split("."):
        m = _PART.fullmatch(part)
        assert m, part  # the mapping model's pattern guarantees it
        out.append((m.group(1), int(m.group(2)) if m.group(2) is not None else None))
    return out


def _fields_of(obj: object) -> list[str]:
    if dataclasses.is_dataclass(obj):
        return [f.name for f in dataclasses.fields(obj) if not f.name.startswith("__")]
    return []


class _FieldMissing(Exception):
    def __init__(self, message: str) -> None:
        super().__init__(message)


def _resolve(obj: object, path: str | None, msgtype: str) -> object:
    """Follow a field path; a missing field raises _FieldMissing listing the fields that exist."""
    done = ""
    for name, index in _parts(path):
        if not hasattr(obj, name) or name.startswith("__"):
            kind = getattr(obj, "__msgtype__", type(obj).__name__)
            fields = _fields_of(obj)
            listed = ", ".join(fields) if fields else "none (it is a plain value)"
            where = f"{msgtype}.{done} ({kind})" if done else msgtype
            raise _FieldMissing(f"{where} has no field '{name}'; its fields are: {listed}")
        obj = getattr(obj, name)
        done += ("." if done else "") + name
        if index is not None:
            try:
                obj = obj[index]  # type: ignore[index]
            except (IndexError, TypeError, KeyError):
                raise _FieldMissing(f"{msgtype}.{done} has no element [{index}]") from None
            done += f"[{index}]"
    return obj


def _time_of(stamp: object) -> float | None:
    sec = getattr(stamp, "sec", getattr(stamp, "secs", None))
    nsec = getattr(stamp, "nanosec", getattr(stamp, "nsecs", None))
    if sec is None or nsec is None:
        return None
    t = float(sec) + float(nsec) * 1e-9
    return t if t > 0 else None


def _stamp(msg: object, source: Source, bag_time: float, msgtype: str) -> float:
    if source.stamp == "bag":
        return bag_time
    if source.stamp != "header":
        t = _time_of(_resolve(msg, source.stamp, msgtype))
        if t is None:
            raise _FieldMissing(f"{msgtype}.{source.stamp} is not a time (needs sec and nanosec)")
        return t
    parts = source.field.split(".") if source.field else []
    for n in range(len(parts), -1, -1):
        try:
            obj = _resolve(msg, ".".join(parts[:n]) or None, msgtype)
        except _FieldMissing:
            continue
        header = getattr(obj, "header", None)
        if header is not None:
            t = _time_of(getattr(header, "stamp", None))
            if t is not None:
                return t
    return bag_time


# -- extracting signals ---------------------------------------------------------------------------


def _number(value: object, what: str) -> float:
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise _FieldMissing(f"{what} is not a number (got {type(value).__name__})") from None


def _image(obj: object, msgtype: str) -> np.ndarray:
    import cv2

    data = np.frombuffer(bytes(getattr(obj, "data", b"")), dtype=np.uint8)
    if hasattr(obj, "encoding"):
        h, w, enc = int(obj.height), int(obj.width), str(obj.encoding).lower()  # type: ignore[attr-defined]
        step = int(getattr(obj, "step", 0)) or None
        channels = {"rgb8": 3, "bgr8": 3, "8uc3": 3, "rgba8": 4, "bgra8": 4, "mono8": 1, "8uc1": 1,
                    "mono16": 2, "16uc1": 2}.get(enc)
        if channels is None:
            raise _FieldMissing(f"{msgtype}: image encoding '{enc}' is not supported (rgb8, bgr8, rgba8, bgra8, "
                                f"mono8, mono16)")
        row = step or w * channels
        if len(data) < h * row or row < w * channels:
            raise _FieldMissing(f"{msgtype}: image data has {len(data)} bytes, expected {h} rows of {row}")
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
            raise _FieldMissing(f"{msgtype}: cannot decode the compressed image ({obj.format})")
        return cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)
    raise _FieldMissing(f"{msgtype}: the images field is neither a sensor_msgs/Image (height, width, encoding, "
                        f"data) nor a CompressedImage (format, data)")


@dataclass
class _Series:
    """Readings of one section: times and whatever value the extractor returned."""

    times: list[float] = field(default_factory=list)
    values: list[Any] = field(default_factory=list)


def _extractor(section: str, source: Source) -> Callable[[object, str], Any]:
    if section == "images":
        return lambda obj, t: _image(obj, t)
    if section == "action":
        return lambda obj, t: _number(obj, f"{t}.{source.field}")
    if section == "wrench":
        ws: WrenchSource = source  # type: ignore[assignment]

        def wrench(obj: object, t: str) -> list[float]:
            out = []
            for part in (ws.force, ws.torque):
                vec = _resolve(obj, part, f"{t}.{source.field or ''}")
                out += [_number(getattr(vec, axis, None), f"{t}.{part}.{axis}") for axis in "xyz"]
            return out

        return wrench
    if section == "joints":
        js: JointSource = source  # type: ignore[assignment]

        def joints(obj: object, t: str) -> tuple[list[str], np.ndarray, np.ndarray | None, np.ndarray | None]:
            names = [str(n) for n in _resolve(obj, js.name, t)]  # type: ignore[attr-defined]
            arrays = []
            for part in (js.position, js.velocity, js.effort):
                arr = None if part is None else np.asarray(_resolve(obj, part, t), dtype=np.float64).reshape(-1)
                arrays.append(arr if arr is not None and len(arr) == len(names) else None)
            if arrays[0] is None:
                raise _FieldMissing(f"{t}: {js.position} must have one value per name ({len(names)})")
            return names, arrays[0], arrays[1], arrays[2]

        return joints
    gs: GripperSource = source  # type: ignore[assignment]

    def gripper(obj: object, t: str) -> float | None:
        if gs.joint is None:
            return _number(obj, f"{t}.{source.field}")
        names = [str(n) for n in getattr(obj, "name", [])]
        if not hasattr(obj, "position"):
            raise _FieldMissing(f"{t}: gripper.joint needs a JointState field (name, position)")
        if gs.joint not in names:
            return None  # this message carries other joints
        return _number(obj.position[names.index(gs.joint)], f"{t}.position")  # type: ignore[attr-defined]

    return gripper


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
            raise MappingError(f"{_where(mapping, (name, 'topic'))}: the bag {bag.path} has no topic "
                               f"'{source.topic}'; its topics are: {listed}")
    by_topic: dict[str, list[str]] = {}
    for name, source in sections.items():
        by_topic.setdefault(source.topic, []).append(name)
    extract = {name: _extractor(name, source) for name, source in sections.items()}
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
                    value = extract[name](_resolve(msg, source.field, connection.msgtype), connection.msgtype)
                    if value is None:
                        continue
                    t = _stamp(msg, source, bag_time, connection.msgtype)
                except _FieldMissing as exc:
                    raise MappingError(f"{_where(mapping, (name, 'field'))}: {exc}") from None
                series[name].times.append(t)
                series[name].values.append(value)
    except (MappingError, TrialError):
        raise
    except Exception as exc:  # noqa: BLE001  - a truncated or corrupt bag
        raise TrialError(f"{bag.path}: cannot read the bag's messages ({type(exc).__name__}: {exc})") from None

    notes: list[str] = []
    for name, s in series.items():
        if not s.times:
            raise MappingError(f"{_where(mapping, (name,))}: no readings on topic {sections[name].topic} "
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

    # Times start at the first frame: reports then read "12.3 s into the trial", not a Unix time.
    origin = float(frame_times[0])
    frame_times = frame_times - origin
    for stream in streams.values():
        stream.times = stream.times - origin
    labels = Labels(outcome=outcome)
    trial = Trial(name=bag.path.stem, frame_times=frame_times, frames=frames, streams=streams,
                  joint_names=joint_names, actions=actions, labels=labels, task=task or mapping.task,
                  robot=mapping.robot, path=bag.path)
    return ImportResult(trial=trial, topics=topics, notes=notes, time_origin=origin)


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
        raise MappingError(f"{_where(mapping, ('joints', 'joints'))}: joints {missing} never appear on "
                           f"{source.topic}; the joints there are: {listed}")
    column = {n: k for k, n in enumerate(names)}
    latest = np.full((3, len(names)), np.nan)
    has_rate = [True, source.velocity is not None, source.effort is not None]
    times: list[float] = []
    rows: list[np.ndarray] = []
    for i in order:
        msg_names, pos, vel, eff = s.values[i]
        hit = False
        for k, arr in enumerate((pos, vel, eff)):
            if arr is None:
                if k and any(n in column for n in msg_names):
                    has_rate[k] = False
                continue
            for n, v in zip(msg_names, arr):
                if n in column:
                    latest[k, column[n]] = v
                    hit = True
        if hit and np.isfinite(latest[0]).all():
            times.append(s.times[i])
            rows.append(latest.copy())
    if not rows:
        raise MappingError(f"{_where(mapping, ('joints',))}: no message on {source.topic} gives positions of "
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
