"""import-bag: real BIRL Baxter bags, generated ROS 1 and ROS 2 bags, mapping errors, taskmon info."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from taskmon.cli import main
from taskmon.errors import MappingError
from taskmon.trial import load_trial
from taskmon.trial.bags import gripper_state, import_bag, load_mapping, parse_mapping

pytest.importorskip("rosbags")

BIRL = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "real" / "birl_baxter_pick_place"
BIRL_BAGS = sorted(BIRL.glob("*/*.bag")) if BIRL.is_dir() else []
TAGS = [0, 1, 2, 5, 3, 4, 0]
NAMES = ["idle", "approach", "grasp", "lift", "carry", "place", "idle"]


# -- the real BIRL bags ---------------------------------------------------------------------------

@pytest.mark.real
@pytest.mark.parametrize("bag", BIRL_BAGS or [None], ids=lambda p: p.name if p else "absent")
def test_birl_bag_imports_with_its_action_sequence(bag: Path | None, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    if bag is None:
        pytest.skip(f"BIRL fixture bags not found in {BIRL}")
    out = tmp_path / bag.stem
    outcome = 1 if bag.parent.name == "anomalous" else 0
    assert main(["import-bag", str(bag), "--mapping", "birl_baxter", "--out", str(out),
                 "--outcome", str(outcome)]) == 0
    trial = load_trial(out)
    assert [a for a, _, _ in trial.action_segments()] == TAGS
    assert 90.0 < trial.fps < 101.0  # ~100 Hz tag messages (day2_s06 repeats some stamps: ~94 Hz)
    assert not trial.has_video
    assert trial.task == "birl_pick_place" and trial.robot == "baxter"
    assert trial.labels.outcome == outcome
    assert trial.streams["wrench"].values.shape[1] == 6
    assert "r_gripper_l_finger_joint" in trial.joint_names and "right_s0" in trial.joint_names
    gripper = trial.per_frame("gripper")[:, 0]
    assert set(np.unique(gripper)) <= {-0.5, 0.0, 0.5}
    carry = trial.actions == 3
    assert np.all(gripper[carry] == 0.5)  # the object is held while carrying
    fz = trial.per_frame("wrench")[:, 2]
    assert np.median(fz[carry]) - np.median(fz[trial.actions == 1]) > 4.0  # its weight is felt (~8 N)
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    lines = [line.strip() for line in text.splitlines() if line.strip()[:2] in {f"{t} " for t in TAGS}]
    assert [line.split(":")[0] for line in lines] == [f"{t} {n}" for t, n in zip(TAGS, NAMES)]
    assert "video: none" in text and "stream wrench" in text


@pytest.mark.real
def test_birl_day1_bias_is_visible(tmp_path: Path) -> None:
    day1, day2 = BIRL / "nominal" / "day1_S02.bag", BIRL / "nominal" / "day2_s01.bag"
    if not (day1.exists() and day2.exists()):
        pytest.skip("BIRL fixture bags not found")
    mapping = load_mapping("birl_baxter")
    idle_fz = []
    for bag in (day1, day2):
        trial = import_bag(bag, mapping).trial
        idle_fz.append(np.median(trial.per_frame("wrench")[trial.actions == 0, 2]))
    assert 12.0 < idle_fz[0] - idle_fz[1] < 22.0  # about +17 N on day 1


@pytest.mark.real
def test_mapping_naming_a_missing_topic_lists_the_bag_topics(tmp_path: Path) -> None:
    bag = BIRL / "nominal" / "day2_s02.bag"
    if not bag.exists():
        pytest.skip("BIRL fixture bags not found")
    text = "action:\n  topic: /tags\n  field: tag\n"
    with pytest.raises(MappingError) as info:
        import_bag(bag, parse_mapping(text, file="m.yaml"))
    message = str(info.value)
    assert "m.yaml:2:10: action.topic" in message
    assert "no topic '/tags'" in message and "/tag_multimodal (birl_baxter_tasks/msg/Tag_MultiModal)" in message
    text = "action:\n  topic: /tag_multimodal\n  field: tags\n"
    with pytest.raises(MappingError) as info:
        import_bag(bag, parse_mapping(text, file="m.yaml"))
    message = str(info.value)
    assert "m.yaml:3:10: action.field" in message
    assert "has no field 'tags'" in message and "joint_state" in message and "tag" in message


# -- generated bags --------------------------------------------------------------------------------

CUSTOM_MSG = "std_msgs/Header header\nint32 phase\ngeometry_msgs/Wrench wrench\n"


def write_ros1_bag(path: Path, n: int = 50, with_images: bool = True) -> None:
    """A ROS 1 bag with a custom message type (phase + wrench), joint states and images."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg(CUSTOM_MSG, "demo_msgs/msg/Phase"))
    T = store.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    Vector3, Wrench = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Wrench"]
    with Writer(path) as writer:
        phase_c = writer.add_connection("/phase", "demo_msgs/msg/Phase", typestore=store)
        joint_c = writer.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=store)
        image_c = writer.add_connection("/camera/image", "sensor_msgs/msg/Image", typestore=store)
        for i in range(n):
            t = 100.0 + i * 0.01
            stamp = Time(sec=int(t), nanosec=int(round((t % 1) * 1e9)))
            header = Header(seq=i, stamp=stamp, frame_id="")
            msg = T["demo_msgs/msg/Phase"](header=header, phase=i * 3 // n,
                                          wrench=Wrench(force=Vector3(x=0.0, y=0.0, z=float(i)),
                                                        torque=Vector3(x=1.0, y=2.0, z=3.0)))
            ns = int(round(t * 1e9))
            writer.write(phase_c, ns, store.serialize_ros1(msg, "demo_msgs/msg/Phase"))
            joints = T["sensor_msgs/msg/JointState"](header=header, name=["a", "b"] if i % 2 == 0 else ["finger"],
                                                     position=np.array([i, -i] if i % 2 == 0 else [0.01 * i], float),
                                                     velocity=np.array([], float), effort=np.array([], float))
            writer.write(joint_c, ns + 1000, store.serialize_ros1(joints, "sensor_msgs/msg/JointState"))
            if with_images and i % 5 == 0:
                pixels = np.zeros((6, 8, 3), dtype=np.uint8)
                pixels[:, :, 2] = 5 * i  # red (bgr8 channel 2)
                image = T["sensor_msgs/msg/Image"](header=header, height=6, width=8, encoding="bgr8", is_bigendian=0,
                                                   step=24, data=pixels.reshape(-1))
                writer.write(image_c, ns + 2000, store.serialize_ros1(image, "sensor_msgs/msg/Image"))


ROS1_MAPPING = """\
task: demo
clock: action
action: {topic: /phase, field: phase}
wrench: {topic: /phase, field: wrench}
joints: {topic: /joint_states, joints: [a, b, finger]}
gripper: {topic: /joint_states, joint: finger, thresholds: [0.15, 0.35], closed_when: above}
"""


def test_ros1_bag_with_custom_type(tmp_path: Path) -> None:
    bag = tmp_path / "demo.bag"
    write_ros1_bag(bag, with_images=False)
    result = import_bag(bag, parse_mapping(ROS1_MAPPING, file="m.yaml"))
    trial = result.trial
    assert trial.n_frames == 50 and abs(trial.fps - 100.0) < 0.5
    assert [a for a, _, _ in trial.action_segments()] == [0, 1, 2]
    np.testing.assert_allclose(trial.streams["wrench"].values[:, 2], np.arange(50))
    np.testing.assert_allclose(trial.streams["wrench"].values[0, 3:], [1, 2, 3])
    # joints arrive split over messages: rows start once a, b and finger have all been seen
    pos = trial.streams["joint_positions"]
    assert pos.names == ("a", "b", "finger") and np.isfinite(pos.values).all()
    np.testing.assert_allclose(pos.values[-1], [48, -48, 0.49])
    assert "joint_velocities" not in trial.streams  # the messages carry no velocities
    g = trial.per_frame("gripper")[:, 0]
    assert g[0] == -0.5 and g[-1] == 0.5 and 0.0 in g


def test_ros1_images_become_the_clock(tmp_path: Path) -> None:
    bag = tmp_path / "demo.bag"
    write_ros1_bag(bag)
    mapping = parse_mapping(ROS1_MAPPING.replace("clock: action\n", "") + "images: {topic: /camera/image}\n")
    out = tmp_path / "trial"
    trial = import_bag(bag, mapping).trial
    assert trial.n_frames == 10 and trial.has_video
    frame = trial.frames[3]
    assert frame.shape == (6, 8, 3) and frame[0, 0, 0] == 75 and frame[0, 0, 2] == 0  # bgr8 -> RGB
    from taskmon.trial import write_trial

    write_trial(trial, out)
    back = load_trial(out)
    assert back.has_video and len(back.frames) == 10
    assert [a for a, _, _ in back.action_segments()] == [0, 1, 2]


def test_ros2_bag(tmp_path: Path) -> None:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.LATEST)
    T = store.types
    path = tmp_path / "ros2bag"
    with Writer(path, version=9) as writer:
        wc = writer.add_connection("/ft", "geometry_msgs/msg/WrenchStamped", typestore=store)
        ac = writer.add_connection("/skill", "std_msgs/msg/Int32", typestore=store)
        for i in range(30):
            t = 5.0 + i * 0.02
            stamp = T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int(round((t % 1) * 1e9)))
            header = T["std_msgs/msg/Header"](stamp=stamp, frame_id="ft")
            vec = T["geometry_msgs/msg/Vector3"]
            wrench = T["geometry_msgs/msg/WrenchStamped"](header=header, wrench=T["geometry_msgs/msg/Wrench"](
                force=vec(x=float(i), y=0.0, z=0.0), torque=vec(x=0.0, y=0.0, z=0.0)))
            ns = int(round(t * 1e9))
            writer.write(wc, ns, store.serialize_cdr(wrench, "geometry_msgs/msg/WrenchStamped"))
            writer.write(ac, ns, store.serialize_cdr(T["std_msgs/msg/Int32"](data=i // 10), "std_msgs/msg/Int32"))
    mapping = parse_mapping("action: {topic: /skill, field: data}\nwrench: {topic: /ft, field: wrench}\n")
    result = import_bag(path, mapping)
    trial = result.trial
    assert result.time_origin == pytest.approx(5.0)
    assert trial.n_frames == 30 and abs(trial.fps - 50.0) < 0.5  # Int32 has no header: bag times
    assert [a for a, _, _ in trial.action_segments()] == [0, 1, 2]
    np.testing.assert_allclose(trial.streams["wrench"].values[:, 0], np.arange(30))
    np.testing.assert_allclose(trial.streams["wrench"].times[0], 0.0)  # relative to the first frame


def test_generated_bag_errors(tmp_path: Path) -> None:
    bag = tmp_path / "demo.bag"
    write_ros1_bag(bag, n=10, with_images=False)
    bad = ROS1_MAPPING.replace("joints: [a, b, finger]", "joints: [a, elbow]")
    with pytest.raises(MappingError, match=r"joints \['elbow'\] never appear on /joint_states; the joints there "
                                           r"are: a, b, finger"):
        import_bag(bag, parse_mapping(bad))
    bad = ROS1_MAPPING.replace("field: wrench}", "field: wrench.forces}")
    with pytest.raises(MappingError, match=r"has no field 'forces'; its fields are: force, torque"):
        import_bag(bag, parse_mapping(bad))


def test_not_a_bag(tmp_path: Path) -> None:
    from taskmon.errors import TrialError

    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"#ROSBAG V2.0\nnot really")
    with pytest.raises(TrialError, match="junk.bag: cannot read the bag"):
        import_bag(junk, parse_mapping("action: {topic: /x, field: y}"))
    with pytest.raises(TrialError, match="no such bag"):
        import_bag(tmp_path / "missing.bag", parse_mapping("action: {topic: /x, field: y}"))


def test_mapping_errors_are_positioned() -> None:
    with pytest.raises(MappingError) as info:
        parse_mapping("action:\n  topic: /t\n  feild: tag\n", file="m.yaml")
    text = str(info.value)
    assert "m.yaml:3:3: action.feild: unknown key 'feild' (not part of the bag mapping schema" in text
    assert "action.field: required key 'field' is missing" in text
    with pytest.raises(MappingError, match="names no signal"):
        parse_mapping("task: x\n", file="m.yaml")
    with pytest.raises(MappingError, match="clock 'images' names a section the mapping does not have"):
        parse_mapping("clock: images\naction: {topic: /t, field: tag}\n")
    with pytest.raises(MappingError, match="no such mapping file"):
        load_mapping("no_such_mapping")


def test_bundled_birl_mapping_loads() -> None:
    mapping = load_mapping("birl_baxter")
    assert mapping.action is not None and mapping.action.topic == "/tag_multimodal" and mapping.action.field == "tag"
    assert mapping.clock_section() == "action" and mapping.images is None


def test_gripper_state_thresholds() -> None:
    raw = np.array([0.0208, 0.017, 0.011])
    np.testing.assert_array_equal(gripper_state(raw, (0.015, 0.019)), [-0.5, 0.0, 0.5])
    np.testing.assert_array_equal(gripper_state(raw, (0.015, 0.019), "above"), [0.5, 0.0, -0.5])


def test_import_bag_cli_writes_source_and_labels(tmp_path: Path) -> None:
    bag = tmp_path / "demo.bag"
    write_ros1_bag(bag, n=20, with_images=False)
    mapping = tmp_path / "m.yaml"
    mapping.write_text(ROS1_MAPPING)
    out = tmp_path / "t1"
    assert main(["import-bag", str(bag), "--mapping", str(mapping), "--out", str(out), "--outcome", "2"]) == 0
    assert json.loads((out / "labels" / "t1.json").read_text()) == {"outcome": 2}
    assert json.loads((out / "source.json").read_text())["topics"]["/phase"] == "demo_msgs/msg/Phase"
    mapping.write_text(ROS1_MAPPING.replace("/phase, field: phase", "/phase, field: stage"))
    assert main(["import-bag", str(bag), "--mapping", str(mapping), "--out", str(tmp_path / "t2")]) == 1


def test_ros2_bag_object_boxes_and_camera_pose(tmp_path: Path) -> None:
    """vision_msgs/Detection2DArray (registered from its .msg text, embedded in the bag) and TransformStamped."""
    from ros_message_types import register_vision_msgs
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.LATEST)
    register_vision_msgs(store)
    T = store.types
    path = tmp_path / "ros2bag"
    with Writer(path, version=9) as writer:
        ac = writer.add_connection("/skill", "std_msgs/msg/Int32", typestore=store)
        dc = writer.add_connection("/detections", "vision_msgs/msg/Detection2DArray", typestore=store)
        pc = writer.add_connection("/tf_cam", "geometry_msgs/msg/TransformStamped", typestore=store)
        for i in range(20):
            t = 5.0 + i * 0.05
            ns = int(round(t * 1e9))
            header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=ns % 10**9),
                                              frame_id="cam")
            dets = []
            if not 10 <= i < 13:  # the cup is unseen on three frames
                hyp = T["vision_msgs/msg/ObjectHypothesisWithPose"](
                    hypothesis=T["vision_msgs/msg/ObjectHypothesis"](class_id="cup", score=0.9),
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](
                        pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                                                         orientation=T["geometry_msgs/msg/Quaternion"](
                                                             x=0.0, y=0.0, z=0.0, w=1.0)),
                        covariance=np.zeros(36)))
                bbox = T["vision_msgs/msg/BoundingBox2D"](
                    center=T["vision_msgs/msg/Pose2D"](position=T["vision_msgs/msg/Point2D"](x=10.0 + i, y=20.0),
                                                       theta=0.0), size_x=4.0, size_y=6.0)
                dets.append(T["vision_msgs/msg/Detection2D"](header=header, results=[hyp], bbox=bbox, id="7"))
            writer.write(dc, ns, store.serialize_cdr(T["vision_msgs/msg/Detection2DArray"](header=header,
                                                                                           detections=dets),
                                                     "vision_msgs/msg/Detection2DArray"))
            vec, quat = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
            tf = T["geometry_msgs/msg/TransformStamped"](header=header, child_frame_id="camera", transform=T[
                "geometry_msgs/msg/Transform"](translation=vec(x=1.0, y=2.0, z=float(i)),
                                               rotation=quat(x=0.0, y=0.0, z=1.0, w=0.0)))  # half turn about z
            writer.write(pc, ns, store.serialize_cdr(tf, "geometry_msgs/msg/TransformStamped"))
            writer.write(ac, ns + 1000, store.serialize_cdr(T["std_msgs/msg/Int32"](data=i // 10), "std_msgs/msg/Int32"))
    mapping = parse_mapping("action: {topic: /skill, field: data}\nobjects: {topic: /detections, names: [cup, plate]}\n"
                            "camera_pose: {topic: /tf_cam, field: transform}\n")
    trial = import_bag(path, mapping).trial
    assert trial.n_frames == 20 and set(trial.object_boxes) == {"cup", "plate"}
    cup = trial.object_boxes["cup"]
    np.testing.assert_allclose(cup[0], [8.0, 17.0, 12.0, 23.0])
    np.testing.assert_allclose(cup[19], [27.0, 17.0, 31.0, 23.0])
    assert np.isnan(cup[10:13]).all() and np.isfinite(np.delete(cup, [10, 11, 12], axis=0)).all()
    assert np.isnan(trial.object_boxes["plate"]).all()  # named, never detected
    assert trial.camera_poses is not None and trial.camera_poses.shape == (20, 4, 4)
    np.testing.assert_allclose(trial.camera_poses[5], [[-1, 0, 0, 1], [0, -1, 0, 2], [0, 0, 1, 5], [0, 0, 0, 1]],
                               atol=1e-12)
