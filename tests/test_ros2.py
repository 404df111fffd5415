"""ROS 2 over DDS: wire compatibility of the shipped types, the live assembler, worker and executions.

The end-to-end runs over real DDS on the loopback interface are in
tests/test_ros2_live.py. Everything here skips when the optional
``cyclonedds`` package (the ``ros2`` extra) is absent.
"""

from __future__ import annotations

import json
import math
import threading
import time
import typing

import numpy as np
import pytest

pytest.importorskip("cyclonedds")
rosbags_typesys = pytest.importorskip("rosbags.typesys")

from cyclonedds.idl._type_normalize import get_extended_type_hints  # noqa: E402
from cyclonedds.idl.types import array, sequence  # noqa: E402
from ros_message_types import register_vision_msgs  # noqa: E402

from taskmon.errors import MappingError, TaskmonError  # noqa: E402
from taskmon.monitor.worker import MonitorWorker  # noqa: E402
from taskmon.ros2 import msgs  # noqa: E402
from taskmon.ros2.live import LiveAssembler, section_types, topic_types  # noqa: E402
from taskmon.ros2.replay import events  # noqa: E402
from taskmon.trial.mapping import load_mapping, parse_mapping  # noqa: E402
from taskmon.trial.trial import GRIPPER, JOINT_POSITIONS, WRENCH  # noqa: E402

TYPESTORE = rosbags_typesys.get_typestore(rosbags_typesys.Stores.LATEST)
register_vision_msgs(TYPESTORE)


# -- wire compatibility ---------------------------------------------------------------------------


def _primitive(annotation: object, k: int) -> object:
    name = typing.get_args(annotation)[1] if typing.get_origin(annotation) is typing.Annotated else None
    if name in ("int32",):
        return -70000 - k
    if name in ("uint32",):
        return 70000 + k
    if name == "uint8":
        return 3 + k
    if name == "float64":
        return -1.25 + k
    raise AssertionError(f"no sample for {annotation}")


def sample(cls: type, k: int = 0) -> object:
    """A message whose every field is set, with sequences of odd lengths (alignment matters in CDR)."""
    values: dict[str, object] = {}
    for i, (name, hint) in enumerate(get_extended_type_hints(cls).items()):
        if hint is str:
            values[name] = "ab" * (i % 3) + "c"
        elif hint is bool:
            values[name] = True
        elif isinstance(hint, sequence):
            sub = hint.subtype
            if cls in (msgs.Image, msgs.CompressedImage) and name == "data":
                values[name] = bytes(range(7))
            elif sub is str:
                values[name] = ["j1", "joint_22", "x"]
            elif isinstance(sub, type) and hasattr(sub, "__idl__"):
                values[name] = [sample(sub, j) for j in range(2)]
            else:
                values[name] = [_primitive(sub, j) for j in range(3)]
        elif isinstance(hint, array):
            values[name] = [_primitive(hint.subtype, j) * 0.5 for j in range(hint.length)]
        elif isinstance(hint, type) and hasattr(hint, "__idl__"):
            values[name] = sample(hint, k + i)
        else:
            values[name] = _primitive(hint, k + i)
    return cls(**values)


def ros_name(cls: type) -> str:
    pkg, _, _, name = cls.__idl_typename__.split("::")
    return f"{pkg}/msg/{name.rstrip('_')}"


def to_rosbags(obj: object) -> object:
    rb = TYPESTORE.types[ros_name(type(obj))]
    hints = get_extended_type_hints(type(obj))
    values = {}
    for name, hint in hints.items():
        v = getattr(obj, name)
        if isinstance(v, bytes):
            values[name] = np.frombuffer(v, dtype=np.uint8)
        elif isinstance(hint, (sequence, array)) and v and hasattr(v[0], "__idl__"):
            values[name] = [to_rosbags(x) for x in v]
        elif isinstance(hint, (sequence, array)) and hint.subtype is not str:
            code = typing.get_args(hint.subtype)[1]
            values[name] = np.asarray(v, dtype={"float64": np.float64, "uint8": np.uint8}[code])
        elif hasattr(v, "__idl__"):
            values[name] = to_rosbags(v)
        else:
            values[name] = v
    return rb(**values)


def same(ours: object, theirs: object) -> bool:
    if hasattr(ours, "__idl__"):
        return all(same(getattr(ours, n), getattr(theirs, n)) for n in get_extended_type_hints(type(ours)))
    if isinstance(ours, bytes):
        return ours == bytes(np.asarray(theirs, dtype=np.uint8))
    if isinstance(ours, list) and ours and hasattr(ours[0], "__idl__"):
        return len(ours) == len(theirs) and all(same(a, b) for a, b in zip(ours, theirs))
    if isinstance(ours, list):
        return list(ours) == list(np.asarray(theirs).tolist())
    return ours == theirs


@pytest.mark.parametrize("name", sorted(msgs.TYPES))
def test_every_shipped_type_writes_the_cdr_bytes_of_rosbags_and_reads_them_back(name):
    cls = msgs.TYPES[name]
    assert ros_name(cls) == name and cls.__idl_typename__.startswith(name.split("/")[0] + "::msg::dds_::")
    ours = sample(cls)
    theirs = to_rosbags(ours)
    wire = bytes(TYPESTORE.serialize_cdr(theirs, name))
    assert ours.serialize() == wire
    decoded = cls.deserialize(wire)
    assert decoded == ours
    assert same(decoded, TYPESTORE.deserialize_cdr(wire, name))


def test_the_wire_test_sees_a_wrong_layout():
    """The comparison is not vacuous: one field of the wrong width changes the bytes."""
    ours = sample(msgs.JointState)
    wire = bytes(TYPESTORE.serialize_cdr(to_rosbags(ours), "sensor_msgs/msg/JointState"))
    ours.header.stamp.nanosec += 1
    assert ours.serialize() != wire


def test_names_on_the_wire_and_lookup_errors():
    assert msgs.dds_topic("/joint_states") == "rt/joint_states"
    assert msgs.message_type("sensor_msgs/Image") is msgs.Image
    assert (msgs.stamp(12.25).sec, msgs.stamp(12.25).nanosec) == (12, 250_000_000)
    assert msgs.stamp(2.9999999999).sec == 3 and msgs.stamp(2.9999999999).nanosec == 0  # rounds, never 1e9 ns
    with pytest.raises(TaskmonError, match=r"topic /x: message type 'foo_msgs/msg/Bar' is not one taskmon ships"):
        msgs.message_type("foo_msgs/msg/Bar", "topic /x")


# -- the assembler: topics -> observations ---------------------------------------------------------

MAPPING = """
schema_version: 1
clock: images
images: {topic: /cam, type: sensor_msgs/msg/Image}
joints: {topic: /joints, joints: [a, b]}
wrench: {topic: /ft, field: wrench}
gripper: {topic: /grip, joint: finger, thresholds: [0.015, 0.019]}
action: {topic: /action, field: frame_id, stamp: stamp, type: std_msgs/msg/Header}
"""


def header(t: float) -> msgs.Header:
    return msgs.Header(stamp=msgs.stamp(t))


def image(t: float, value: int) -> msgs.Image:
    data = np.full((2, 3, 3), value, dtype=np.uint8)
    data[..., 2] = 9  # bgr8 on the wire: the blue byte comes first
    return msgs.Image(header=header(t), height=2, width=3, encoding="bgr8", step=9, data=data.tobytes())


class Wall:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_a_frame_waits_for_every_topic_then_takes_their_latest_readings_with_the_bag_conversions():
    wall = Wall()
    asm = LiveAssembler(parse_mapping(MAPPING), sync_wait_s=0.1, wall=wall)
    assert asm.add("/action", msgs.Header(stamp=msgs.stamp(10.0), frame_id="2"), "std_msgs/msg/Header", 0) == []
    js = msgs.JointState(header=header(10.0), name=["b", "x"], position=[2.0, 7.0], velocity=[0.2, 0.7])
    assert asm.add("/joints", js, "sensor_msgs/msg/JointState", 0) == []  # joint a not seen yet: no row
    js = msgs.JointState(header=header(10.01), name=["a"], position=[1.0], velocity=[0.1])
    asm.add("/joints", js, "sensor_msgs/msg/JointState", 0)
    asm.add("/grip", msgs.JointState(header=header(10.0), name=["finger"], position=[0.011]),
            "sensor_msgs/msg/JointState", 0)
    ft = msgs.WrenchStamped(header=header(9.99), wrench=msgs.Wrench(force=msgs.Vector3(1, 2, 3),
                                                                    torque=msgs.Vector3(4, 5, 6)))
    asm.add("/ft", ft, "geometry_msgs/msg/WrenchStamped", 0)
    # the image at 10.0: the wrench has nothing at or after it yet, so the frame waits
    assert asm.add("/cam", image(10.0, 50), "sensor_msgs/msg/Image", 0) == []
    ft.header = header(10.02)
    frames = asm.add("/ft", ft, "geometry_msgs/msg/WrenchStamped", 0)
    assert len(frames) == 1
    obs = frames[0].observation
    assert obs.time == pytest.approx(10.0) and obs.action_id == 2
    assert obs.frame.shape == (2, 3, 3) and obs.frame[0, 0].tolist() == [9, 50, 50]  # bgr8 -> rgb
    assert obs.wrench.tolist() == [1, 2, 3, 4, 5, 6]  # the reading at 9.99, not the later one
    assert obs.sensor_times[WRENCH] == pytest.approx(9.99)
    assert obs.gripper == 0.5  # 0.011 is below closed_below: closed
    # the joint row starts once both joints were seen (10.01): nothing at or before 10.0
    assert obs.joint_positions is None and JOINT_POSITIONS not in obs.sensor_times
    assert frames[0].stamp == pytest.approx(10.0)


def test_a_silent_topic_holds_a_frame_for_sync_wait_at_most_and_the_frame_goes_out_stale():
    wall = Wall()
    asm = LiveAssembler(parse_mapping(MAPPING), sync_wait_s=0.1, wall=wall)
    for t in (1.0, 1.1):
        asm.add("/action", msgs.Header(stamp=msgs.stamp(t), frame_id="1"), "std_msgs/msg/Header", 0)
        asm.add("/grip", msgs.JointState(header=header(t), name=["finger"], position=[0.02]),
                "sensor_msgs/msg/JointState", 0)
        asm.add("/joints", msgs.JointState(header=header(t), name=["a", "b"], position=[1.0, 2.0]),
                "sensor_msgs/msg/JointState", 0)
    assert asm.add("/cam", image(1.0, 1), "sensor_msgs/msg/Image", 0) == []  # no wrench at all yet
    wall.now = 0.05
    assert asm.release() == []
    wall.now = 0.11
    (frame,) = asm.release()
    assert frame.observation.wrench is None and frame.observation.gripper == -0.5
    assert frame.observation.joint_positions.tolist() == [1.0, 2.0]
    assert frame.observation.joint_velocities is None  # the messages had no velocities
    # an image older than a frame already released is skipped and counted
    assert asm.add("/cam", image(0.9, 1), "sensor_msgs/msg/Image", 0) == [] and asm.out_of_order == 1


def test_a_field_the_messages_lack_is_a_mapping_error_at_its_line():
    mapping = parse_mapping(MAPPING.replace("field: wrench", "field: wrnch"), file="m.yaml")
    asm = LiveAssembler(mapping)
    with pytest.raises(MappingError, match=r"m.yaml:6:29: wrench.field: .*has no field 'wrnch'; its fields are: "
                                           r"header, wrench"):
        asm.add("/ft", msgs.WrenchStamped(header=header(1.0)), "geometry_msgs/msg/WrenchStamped", 0)


def test_topic_types_default_per_section_and_must_agree_on_a_shared_topic():
    mapping = parse_mapping("schema_version: 1\nclock: joints\njoints: {topic: /js}\ngripper: {topic: /g}\n"
                            "action: {topic: /a, field: data}\n")
    assert section_types(mapping) == {"joints": "sensor_msgs/msg/JointState", "gripper": "std_msgs/msg/Float64",
                                      "action": "std_msgs/msg/Int32"}
    shared = parse_mapping("schema_version: 1\nclock: joints\njoints: {topic: /js}\n"
                           "gripper: {topic: /js, field: data}\n", file="s.yaml")
    with pytest.raises(MappingError, match=r"s.yaml:4:10: gripper.type: topic /js is read as "
                                           r"sensor_msgs/msg/JointState by another section"):
        topic_types(shared)


# -- replay events ---------------------------------------------------------------------------------


def test_replay_publishes_every_reading_in_time_order_with_the_clock_last_at_equal_times(sim_trial):
    mapping = load_mapping("taskmon_trial")
    out = events(sim_trial, mapping)
    times = [e.time for e in out]
    assert times == sorted(times)
    by_topic = {t: sum(e.topic == t for e in out) for t in {e.topic for e in out}}
    assert by_topic["/camera/image_raw"] == by_topic["/taskmon/action"] == sim_trial.n_frames
    assert by_topic["/taskmon/objects"] == by_topic["/camera/pose"] == sim_trial.n_frames
    assert by_topic["/wrench"] == len(sim_trial.streams[WRENCH].times)
    assert by_topic["/gripper/joint_states"] == len(sim_trial.streams[GRIPPER].times)
    first_frame = next(i for i, e in enumerate(out) if e.topic == "/camera/image_raw")
    assert all(e.time < out[first_frame].time or e.topic != "/camera/image_raw" for e in out[:first_frame])
    at_same_time = [e for e in out if e.time == out[first_frame].time]
    assert at_same_time[-1].topic == "/camera/image_raw"
    action = next(e for e in out if e.topic == "/taskmon/action").build(100.5)
    assert action.frame_id == str(int(sim_trial.actions[0])) and (action.stamp.sec, action.stamp.nanosec) == \
        (100, 500_000_000)
    with pytest.raises(MappingError, match=r"birl_baxter:14:10: joints.topic: replay publishes one signal per "
                                           r"topic; topic /tag_multimodal carries several sections"):
        events(sim_trial, load_mapping("birl_baxter"))
    thresholds = parse_mapping("schema_version: 1\ngripper: {topic: /g, thresholds: [0.1, 0.2]}\n"
                               "action: {topic: /a, field: data}\n")
    with pytest.raises(MappingError, match="replay publishes gripper states"):
        events(sim_trial, thresholds)
    frames, sim_trial.frames = sim_trial.frames, None
    try:
        with pytest.raises(TaskmonError, match="has no video, but the mapping has an images section"):
            events(sim_trial, mapping)
        assert len(events(sim_trial, load_mapping("taskmon_trial_sensors"))) == len(out) - 3 * sim_trial.n_frames
    finally:
        sim_trial.frames = frames


def test_replayed_object_boxes_and_camera_poses_come_back_as_the_offline_observations(sim_trial):
    """Detection2DArray boxes and PoseStamped camera poses, through the replayer's messages and the assembler."""
    from taskmon.observation import observations_from_trial

    mapping = load_mapping("taskmon_trial")
    assert section_types(mapping)["objects"] == "vision_msgs/msg/Detection2DArray"
    assert set(sim_trial.object_boxes) == {"book", "shelf", "end_effector"} and sim_trial.camera_poses is not None
    types = topic_types(mapping)
    asm = LiveAssembler(mapping, objects=["book", "shelf"])
    frames = []
    saved = sim_trial.object_boxes
    sim_trial.object_boxes = {k: v.copy() for k, v in saved.items()}
    sim_trial.object_boxes["book"][3:6] = np.nan  # the book unseen on three frames, the end effector on one
    sim_trial.object_boxes["end_effector"][4] = np.nan
    try:
        out = events(sim_trial, mapping)
        offline = list(observations_from_trial(sim_trial))
    finally:
        sim_trial.object_boxes = saved
    for e in out:
        frames += asm.add(e.topic, msgs.TYPES[types[e.topic]].deserialize(e.build(500.0 + e.time).serialize()),
                          types[e.topic], 0.0)
    frames += asm.flush()
    assert len(frames) == len(offline) == sim_trial.n_frames
    unseen = 0
    for f, o in zip(frames, offline):
        live = f.observation
        np.testing.assert_allclose(live.camera_pose, o.camera_pose, atol=1e-12)
        for name, box in o.object_boxes.items():
            if np.isfinite(box).all():
                np.testing.assert_allclose(live.object_boxes[name], box, atol=1e-9)
            else:  # unseen on this frame: no detection; the task's objects are NaN, as offline
                unseen += 1
                got = live.object_boxes.get(name)
                assert got is None if name == "end_effector" else np.isnan(got).all()
    assert unseen == 4
    # a detection named by its id instead of its class; a field that is no Detection2DArray is a mapping error
    det = next(e for e in out if e.topic == "/taskmon/objects").build(1.0)
    det.detections[0].results = []
    by_id = parse_mapping(MAPPING + "objects: {topic: /o, label: id}\n")
    assert boxes_of(by_id, det).keys() == {d.id for d in det.detections}
    with pytest.raises(MappingError, match=r"objects.field: .*has no results to name its object"):
        boxes_of(parse_mapping(MAPPING + "objects: {topic: /o}\n"), det)
    bad = parse_mapping(MAPPING + "objects: {topic: /o, field: header, type: vision_msgs/msg/Detection2DArray}\n",
                        file="m.yaml")
    with pytest.raises(MappingError, match=r"m.yaml:9:29: objects.field: .*not a Detection2DArray"):
        boxes_of(bad, det)


def boxes_of(mapping, det) -> dict:
    asm = LiveAssembler(mapping)
    asm.add("/o", det, "vision_msgs/msg/Detection2DArray", 0.0)
    return asm.readings["objects"].values[-1]


def test_quaternions_and_matrices_go_both_ways():
    from taskmon.trial.messages import matrix_pose, pose_matrix

    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        m = pose_matrix([1.0, -2.0, 0.5], q)
        assert np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3)) and np.isclose(np.linalg.det(m[:3, :3]), 1.0)
        xyz, back = matrix_pose(m)
        assert xyz == [1.0, -2.0, 0.5] and np.allclose(pose_matrix(xyz, back), m)
    # a half turn about z (trace -1: the branch without w)
    m = pose_matrix([0, 0, 0], [0, 0, 1, 0])
    assert np.allclose(m[:3, :3], np.diag([-1, -1, 1])) and np.allclose(np.abs(matrix_pose(m)[1]), [0, 0, 1, 0])


@pytest.fixture(scope="module")
def sim_trial(tmp_path_factory):
    simulator = pytest.importorskip("taskmon.simulator")
    from taskmon.trial.layouts import load_trial

    root = tmp_path_factory.mktemp("ros2_sim")
    simulator.simulate_dataset("bookshelf_place", 1, 4, root / "data", size=(32, 24), workers=1, progress=False)
    return load_trial(root / "data" / "trial_0000")


# -- the worker ------------------------------------------------------------------------------------


def test_the_worker_drops_the_oldest_items_when_full_and_never_blocks_the_caller():
    gate = threading.Event()
    seen: list[int] = []

    def step(item: int) -> int:
        gate.wait(5)
        seen.append(item)
        return item * 10

    results: list[tuple[int, int]] = []
    worker = MonitorWorker(step, maxsize=3, on_result=lambda i, r: results.append((i, r)))
    try:
        assert worker.submit(0)
        deadline = time.monotonic() + 5
        while worker.pending < 1 or worker._queue and time.monotonic() < deadline:  # 0 taken, now blocked
            time.sleep(0.01)
        for i in range(1, 7):
            worker.submit(i)
        assert worker.dropped == 3  # 1, 2, 3 dropped for 4, 5, 6
        gate.set()
        assert worker.drain(5)
        assert seen == [0, 4, 5, 6] and results[-1] == (6, 60) and worker.latest == 60
        assert worker.call(lambda: "after the queue", timeout_s=5) == "after the queue"
    finally:
        gate.set()
        worker.close()


def test_a_step_that_raises_is_counted_and_the_worker_goes_on():
    errors: list[str] = []
    worker = MonitorWorker(lambda x: 1 / x, on_error=lambda item, exc: errors.append(type(exc).__name__))
    try:
        for x in (1, 0, 2):
            worker.submit(x)
        assert worker.drain(5)
        assert errors == ["ZeroDivisionError"] and worker.errors == 1 and worker.latest == 0.5
    finally:
        worker.close()


def test_json_of_verdicts_is_plain_json():
    assert json.loads(json.dumps({"onset": None, "x": math.pi}))["onset"] is None


# -- a guard following another node's verdicts -----------------------------------------------------


def test_verdict_guard_fails_on_a_remote_alarm_and_says_unmonitored_when_the_node_goes_quiet(monkeypatch):
    import py_trees
    from py_trees.common import Status

    from taskmon.ros2.dds import Participant, loopback_config
    from taskmon.ros2.follow import VerdictGuard
    from taskmon.ros2.live import DIAGNOSTICS_TOPIC, VERDICT_TOPIC

    monkeypatch.setenv("CYCLONEDDS_URI", loopback_config())
    py_trees.blackboard.Blackboard.clear()
    domain = 20 + __import__("os").getpid() % 80
    node = Participant(domain)
    verdicts = node.writer(VERDICT_TOPIC, msgs.String)
    diagnostics = node.writer(DIAGNOSTICS_TOPIC, msgs.DiagnosticArray)
    wall = Wall()
    guard = VerdictGuard(domain=domain, stale_after_s=1.0, namespace="/arm", wall=wall)
    guard.setup()
    deadline = time.monotonic() + 30
    while not (verdicts.get_matched_subscriptions() and diagnostics.get_matched_subscriptions()):
        assert time.monotonic() < deadline, "the guard's readers never matched"
        time.sleep(0.05)
    time.sleep(0.3)

    def tick_until(status, what):
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            guard.tick_once()
            if guard.status == status:
                return
            time.sleep(0.02)
        raise AssertionError(f"{what}: status {guard.status}, {guard.feedback_message}")

    kv = [msgs.KeyValue("execution", "execution_0001"), msgs.KeyValue("verdict", "nominal")]
    diagnostics.write(msgs.DiagnosticArray(status=[msgs.DiagnosticStatus(level=0, values=kv)]))
    tick_until(Status.RUNNING, "nominal")
    explanation = ("Drop during 'carry': the object fell. expectation 'holding': gripper = -0.50, expected above "
                   "0.25. Recovery: pick the object up again")
    verdicts.write(msgs.String(json.dumps({"event": "alarm", "execution": "execution_0001", "name": "carry",
                                           "verdict": "drop", "onset": 0.7, "explanation": explanation})))
    tick_until(Status.FAILURE, "alarm")
    assert guard.feedback_message == ("drop during 'carry' at 0.70 s: expectation 'holding': gripper = -0.50, "
                                      "expected above 0.25. Recovery: pick the object up again")
    reader = py_trees.blackboard.Client(name="r", namespace="/arm")
    for key in ("verdict", "recovery", "level"):
        reader.register_key(key=key, access=py_trees.common.Access.READ)
    assert (reader.verdict, reader.recovery, reader.level) == ("drop", "pick the object up again", "error")
    # a new execution clears the failure; then silence: unmonitored, never nominal
    kv[0] = msgs.KeyValue("execution", "execution_0002")
    diagnostics.write(msgs.DiagnosticArray(status=[msgs.DiagnosticStatus(level=0, values=kv)]))
    tick_until(Status.RUNNING, "next execution")
    wall.now += 5.0
    guard.tick_once()
    assert guard.status == Status.RUNNING and reader.verdict == "unmonitored" and reader.level == "stale"
    guard.fail_when_unmonitored = True
    guard.tick_once()
    assert guard.status == Status.FAILURE and guard.feedback_message.startswith("unmonitored: nothing from")


# -- the command line refuses bad input with one clear line ------------------------------------------


def test_replay_and_live_refuse_bad_input_with_a_clear_error(sim_trial, tmp_path, capsys):
    from taskmon.cli import main

    assert main(["replay", str(tmp_path / "nope"), "--topics", "taskmon_trial"]) == 1
    assert "nope: no such trial or bag" in capsys.readouterr().err
    assert main(["replay", str(sim_trial.path), "--topics", "no_such_mapping"]) == 1
    err = capsys.readouterr().err
    assert "no_such_mapping: no such mapping file, and no bundled mapping of that name" in err
    assert "taskmon_trial" in err and "Traceback" not in err
    assert main(["replay", str(sim_trial.path), "--topics", "taskmon_trial", "--rate", "0"]) == 1
    assert "--rate: expected a positive number, got 0.0" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("schema_version: 1\nimages: {topic: /cam, type: foo_msgs/msg/Bar}\n")
    assert main(["replay", str(sim_trial.path), "--topics", str(bad)]) == 1
    assert "bad.yaml:2:29: images.type: message type 'foo_msgs/msg/Bar' is not one taskmon ships" in \
        capsys.readouterr().err
    models = tmp_path / "models"
    assert main(["live", "--task", "bookshelf_place", "--models", str(models), "--topics", "taskmon_trial",
                 "--out", str(tmp_path / "out"), "--queue", "0"]) == 1
    assert "--queue: expected at least 1 frame, got 0" in capsys.readouterr().err
    assert main(["live", "--task", "bookshelf_place", "--models", str(models), "--topics", "taskmon_trial",
                 "--out", str(tmp_path / "out"), "--domain", "300"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.strip()
