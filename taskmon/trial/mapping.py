"""The topic mapping format: which topics and fields of ROS messages make up a trial.

One format serves recorded bags (``taskmon import-bag``, :mod:`taskmon.trial.bags`)
and live topics (``taskmon live`` / ``taskmon replay``, :mod:`taskmon.ros2`):
per signal (images, joints, wrench, gripper, action, objects, camera_pose) a topic, a field path
inside its messages and where its timestamps come from; ``clock`` names the
signal whose times are the frame times. The conversions from messages to
signal values are in :mod:`taskmon.trial.messages`, shared by both paths.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from taskmon.errors import MappingError
from taskmon.task.loading import format_path, parse_positioned, read_yaml_text, yaml_limits

FIELD_PATH = r"^[A-Za-z_][A-Za-z0-9_]*(\[\d+\])?(\.[A-Za-z_][A-Za-z0-9_]*(\[\d+\])?)*$"
FieldPath = Field(pattern=FIELD_PATH, description="Dotted path inside the message, e.g. wrench_stamped.wrench "
                  "or data[0].")


#: The signal sections of a mapping, in order.
SECTIONS = ("images", "joints", "wrench", "gripper", "action", "objects", "camera_pose")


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
    type: str | None = Field(default=None, pattern=r"^[A-Za-z_][A-Za-z0-9_]*/msg/[A-Za-z_][A-Za-z0-9_]*$",
                             description="ROS 2 message type of the topic (pkg/msg/Type), for live topics: a bag "
                             "knows its types; over DDS the subscriber must name them (default per section: "
                             "sensor_msgs/msg/Image, sensor_msgs/msg/JointState, geometry_msgs/msg/WrenchStamped, "
                             "std_msgs/msg/Float64 or JointState with 'joint', std_msgs/msg/Int32, "
                             "vision_msgs/msg/Detection2DArray, geometry_msgs/msg/PoseStamped).")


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


class ObjectsSource(Source):
    """Object boxes in the image: a vision_msgs/Detection2DArray-like field (``detections``, each with a
    ``bbox`` of ``center.position.x/y``, ``size_x``, ``size_y`` in pixels, and a name).

    ``label``: where a detection's object name is, ``class_id`` (its first result's
    ``hypothesis.class_id``) or ``id`` (the detection's id). ``names``: the objects
    the trials have boxes for; one absent from a message is unseen on that frame
    (NaN box, as in object_boxes.json). Default: the task's ``objects``, live.
    """

    label: Literal["class_id", "id"] = "class_id"
    names: list[str] | None = Field(default=None, min_length=1)


class CameraPoseSource(Source):
    """The camera pose in the robot base frame: a geometry_msgs/Pose-like field (``position``,
    ``orientation``) or a Transform-like one (``translation``, ``rotation``), e.g. PoseStamped field
    ``pose`` or TransformStamped field ``transform``."""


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
    objects: ObjectsSource | None = None
    camera_pose: CameraPoseSource | None = None

    def sections(self) -> dict[str, Source]:
        return {name: getattr(self, name) for name in SECTIONS if getattr(self, name) is not None}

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
    elif getattr(mapping, mapping.clock_section()) is None or mapping.clock_section() not in ("images", "action",
                                                                                            "joints", "wrench"):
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


def where(mapping: BagMapping, path: tuple[Any, ...]) -> str:
    """``file:line:col: field.path`` of a place in a loaded mapping (for error messages)."""
    return _where(mapping, path)
