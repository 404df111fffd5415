"""ROS 2 message types as Cyclone DDS IDL structs, so taskmon talks to ROS 2 nodes without rclpy.

Each class carries the type name ROS 2 gives its message on the wire
(``std_msgs::msg::dds_::Header_``) and serialises to the same CDR bytes a
ROS 2 node (or ``rosbags``) produces: XCDR1, little endian, final
extensibility. :data:`TYPES` maps the ROS name (``std_msgs/msg/Header``) to
the class; :func:`message_type` looks one up with a clear error. Topics are
named as ROS 2 names them on DDS: ``/joint_states`` is ``rt/joint_states``
(:func:`dds_topic`).

Shipped: builtin_interfaces Time; std_msgs Header, String, Float64, Int32;
sensor_msgs JointState, Image, CompressedImage, CameraInfo (+ RegionOfInterest);
geometry_msgs Vector3, Wrench, WrenchStamped, Point, Quaternion, Pose, PoseStamped,
PoseWithCovariance, Transform, TransformStamped; vision_msgs (ROS 2 Humble and later) Point2D, Pose2D,
BoundingBox2D, ObjectHypothesis, ObjectHypothesisWithPose, Detection2D, Detection2DArray (object boxes);
diagnostic_msgs KeyValue, DiagnosticStatus, DiagnosticArray.
"""


from dataclasses import dataclass, field
from typing import Any

from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float64, int32, sequence, uint8, uint32

from taskmon.errors import TaskmonError


def _ros(pkg: str, name: str) -> str:
    return f"{pkg}::msg::dds_::{name}_"


@dataclass
class Time(IdlStruct, typename=_ros("builtin_interfaces", "Time")):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename=_ros("std_msgs", "Header")):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class String(IdlStruct, typename=_ros("std_msgs", "String")):
    data: str = ""


@dataclass
class Float64(IdlStruct, typename=_ros("std_msgs", "Float64")):
    data: float64 = 0.0


@dataclass
class Int32(IdlStruct, typename=_ros("std_msgs", "Int32")):
    data: int32 = 0


@dataclass
class JointState(IdlStruct, typename=_ros("sensor_msgs", "JointState")):
    header: Header = field(default_factory=Header)
    name: sequence[str] = field(default_factory=list)
    position: sequence[float64] = field(default_factory=list)
    velocity: sequence[float64] = field(default_factory=list)
    effort: sequence[float64] = field(default_factory=list)


@dataclass
class Image(IdlStruct, typename=_ros("sensor_msgs", "Image")):
    header: Header = field(default_factory=Header)
    height: uint32 = 0
    width: uint32 = 0
    encoding: str = ""
    is_bigendian: uint8 = 0
    step: uint32 = 0
    data: sequence[uint8] = field(default_factory=bytes)  # raw bytes in Python (see _raw_bytes)


@dataclass
class CompressedImage(IdlStruct, typename=_ros("sensor_msgs", "CompressedImage")):
    header: Header = field(default_factory=Header)
    format: str = ""
    data: sequence[uint8] = field(default_factory=bytes)  # raw bytes in Python (see _raw_bytes)


@dataclass
class RegionOfInterest(IdlStruct, typename=_ros("sensor_msgs", "RegionOfInterest")):
    x_offset: uint32 = 0
    y_offset: uint32 = 0
    height: uint32 = 0
    width: uint32 = 0
    do_rectify: bool = False


@dataclass
class CameraInfo(IdlStruct, typename=_ros("sensor_msgs", "CameraInfo")):
    header: Header = field(default_factory=Header)
    height: uint32 = 0
    width: uint32 = 0
    distortion_model: str = ""
    d: sequence[float64] = field(default_factory=list)
    k: array[float64, 9] = field(default_factory=lambda: [0.0] * 9)
    r: array[float64, 9] = field(default_factory=lambda: [0.0] * 9)
    p: array[float64, 12] = field(default_factory=lambda: [0.0] * 12)
    binning_x: uint32 = 0
    binning_y: uint32 = 0
    roi: RegionOfInterest = field(default_factory=RegionOfInterest)


@dataclass
class Vector3(IdlStruct, typename=_ros("geometry_msgs", "Vector3")):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Wrench(IdlStruct, typename=_ros("geometry_msgs", "Wrench")):
    force: Vector3 = field(default_factory=Vector3)
    torque: Vector3 = field(default_factory=Vector3)


@dataclass
class WrenchStamped(IdlStruct, typename=_ros("geometry_msgs", "WrenchStamped")):
    header: Header = field(default_factory=Header)
    wrench: Wrench = field(default_factory=Wrench)


@dataclass
class Point(IdlStruct, typename=_ros("geometry_msgs", "Point")):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename=_ros("geometry_msgs", "Quaternion")):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Pose(IdlStruct, typename=_ros("geometry_msgs", "Pose")):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseStamped(IdlStruct, typename=_ros("geometry_msgs", "PoseStamped")):
    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@dataclass
class PoseWithCovariance(IdlStruct, typename=_ros("geometry_msgs", "PoseWithCovariance")):
    pose: Pose = field(default_factory=Pose)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class Transform(IdlStruct, typename=_ros("geometry_msgs", "Transform")):
    translation: Vector3 = field(default_factory=Vector3)
    rotation: Quaternion = field(default_factory=Quaternion)


@dataclass
class TransformStamped(IdlStruct, typename=_ros("geometry_msgs", "TransformStamped")):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    transform: Transform = field(default_factory=Transform)


# vision_msgs 4.x (ROS 2 Humble and later): object detections with their image boxes


@dataclass
class Point2D(IdlStruct, typename=_ros("vision_msgs", "Point2D")):
    x: float64 = 0.0
    y: float64 = 0.0


@dataclass
class Pose2D(IdlStruct, typename=_ros("vision_msgs", "Pose2D")):
    position: Point2D = field(default_factory=Point2D)
    theta: float64 = 0.0


@dataclass
class BoundingBox2D(IdlStruct, typename=_ros("vision_msgs", "BoundingBox2D")):
    center: Pose2D = field(default_factory=Pose2D)
    size_x: float64 = 0.0
    size_y: float64 = 0.0


@dataclass
class ObjectHypothesis(IdlStruct, typename=_ros("vision_msgs", "ObjectHypothesis")):
    class_id: str = ""
    score: float64 = 0.0


@dataclass
class ObjectHypothesisWithPose(IdlStruct, typename=_ros("vision_msgs", "ObjectHypothesisWithPose")):
    hypothesis: ObjectHypothesis = field(default_factory=ObjectHypothesis)
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)


@dataclass
class Detection2D(IdlStruct, typename=_ros("vision_msgs", "Detection2D")):
    header: Header = field(default_factory=Header)
    results: sequence[ObjectHypothesisWithPose] = field(default_factory=list)
    bbox: BoundingBox2D = field(default_factory=BoundingBox2D)
    id: str = ""


@dataclass
class Detection2DArray(IdlStruct, typename=_ros("vision_msgs", "Detection2DArray")):
    header: Header = field(default_factory=Header)
    detections: sequence[Detection2D] = field(default_factory=list)


@dataclass
class KeyValue(IdlStruct, typename=_ros("diagnostic_msgs", "KeyValue")):
    key: str = ""
    value: str = ""


#: diagnostic_msgs/DiagnosticStatus levels.
OK, WARN, ERROR, STALE = 0, 1, 2, 3


@dataclass
class DiagnosticStatus(IdlStruct, typename=_ros("diagnostic_msgs", "DiagnosticStatus")):
    level: uint8 = 0
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: sequence[KeyValue] = field(default_factory=list)


@dataclass
class DiagnosticArray(IdlStruct, typename=_ros("diagnostic_msgs", "DiagnosticArray")):
    header: Header = field(default_factory=Header)
    status: sequence[DiagnosticStatus] = field(default_factory=list)


def _raw_bytes(cls: type[Any], member: str) -> None:
    """Read and write a sequence<uint8> member as ``bytes``: same wire bytes and type information, but an
    image is copied once instead of being packed and unpacked as a list of ints (16 ms for 320 x 240 RGB)."""
    from cyclonedds.idl._machinery import BytesMachine

    idl = cls.__idl__
    idl.populate()
    idl.v1_machine.members_machines[member] = BytesMachine()
    idl.v2_machine.members_machines[member] = BytesMachine()


_raw_bytes(Image, "data")
_raw_bytes(CompressedImage, "data")

#: ROS 2 message name -> IDL struct.
TYPES: dict[str, type[Any]] = {
    "builtin_interfaces/msg/Time": Time,
    "std_msgs/msg/Header": Header,
    "std_msgs/msg/String": String,
    "std_msgs/msg/Float64": Float64,
    "std_msgs/msg/Int32": Int32,
    "sensor_msgs/msg/JointState": JointState,
    "sensor_msgs/msg/Image": Image,
    "sensor_msgs/msg/CompressedImage": CompressedImage,
    "sensor_msgs/msg/RegionOfInterest": RegionOfInterest,
    "sensor_msgs/msg/CameraInfo": CameraInfo,
    "geometry_msgs/msg/Vector3": Vector3,
    "geometry_msgs/msg/Wrench": Wrench,
    "geometry_msgs/msg/WrenchStamped": WrenchStamped,
    "geometry_msgs/msg/Point": Point,
    "geometry_msgs/msg/Quaternion": Quaternion,
    "geometry_msgs/msg/Pose": Pose,
    "geometry_msgs/msg/PoseStamped": PoseStamped,
    "geometry_msgs/msg/PoseWithCovariance": PoseWithCovariance,
    "geometry_msgs/msg/Transform": Transform,
    "geometry_msgs/msg/TransformStamped": TransformStamped,
    "vision_msgs/msg/Point2D": Point2D,
    "vision_msgs/msg/Pose2D": Pose2D,
    "vision_msgs/msg/BoundingBox2D": BoundingBox2D,
    "vision_msgs/msg/ObjectHypothesis": ObjectHypothesis,
    "vision_msgs/msg/ObjectHypothesisWithPose": ObjectHypothesisWithPose,
    "vision_msgs/msg/Detection2D": Detection2D,
    "vision_msgs/msg/Detection2DArray": Detection2DArray,
    "diagnostic_msgs/msg/KeyValue": KeyValue,
    "diagnostic_msgs/msg/DiagnosticStatus": DiagnosticStatus,
    "diagnostic_msgs/msg/DiagnosticArray": DiagnosticArray,
}


def message_type(name: str, where: str = "") -> type[Any]:
    """The IDL struct of a ROS 2 message name (``sensor_msgs/msg/Image``; ``sensor_msgs/Image`` works too)."""
    parts = name.split("/")
    full = f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name
    if full not in TYPES:
        raise TaskmonError(f"{where + ': ' if where else ''}message type {name!r} is not one taskmon ships; "
                           f"shipped: {', '.join(sorted(TYPES))}")
    return TYPES[full]


def dds_topic(topic: str) -> str:
    """ROS 2 topic name -> DDS topic name (``/joint_states`` -> ``rt/joint_states``)."""
    return "rt/" + topic.lstrip("/")


def stamp(seconds: float) -> Time:
    """A time in seconds -> builtin_interfaces/Time (rounded to the nanosecond)."""
    ns = int(round(seconds * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
