"""One simulated execution: a scenario's plan turned into frames, sensor streams and ground truth.

A scenario (bookshelf, handover, pick-and-place) decides what happens: the
commanded joint trajectory, the world, the objects' motion as functions of
time, the load on the wrist and the failure's effects, and the action and
human timelines. :func:`render_episode` does the rest the same way for all:
forward kinematics at the camera, joint and wrench rates, the camera pose
per frame (so a head camera moves whenever the torso or head moves, and a
camera on a tripod, a fixed frame of the URDF, stays put), rendering with
lighting and sensor noise, object boxes, and a :class:`Trial`. The robot's
frames and joints it needs (camera, force-torque sensor, end effector,
finger joint) are the episode's :class:`Rig`.

Time: frame ``k`` is at ``k / fps`` seconds plus sub-millisecond jitter;
joints are sampled at 50 Hz and the wrench at 100 Hz, from 0 to the end.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from taskmon.robot.model import RobotModel
from taskmon.simulator.motion import JointTrajectory, interval_frames, timeline_ids
from taskmon.simulator.render import (
    FaceSet,
    Placed,
    Renderer,
    RigidParts,
    TexturedPlane,
    points_box_2d,
    solid_box_2d,
)
from taskmon.simulator.sensors import gripper_state, joint_readings, wrench_readings
from taskmon.simulator.shapes import NEAR_OBJECTS, Solid
from taskmon.task.model import TaskModel
from taskmon.trial.trial import (
    GRIPPER,
    JOINT_POSITIONS,
    JOINT_VELOCITIES,
    WRENCH,
    WRENCH_AXES,
    FrameSource,
    Labels,
    Stream,
    Trial,
)

JOINT_RATE = 50.0
WRENCH_RATE = 100.0


@dataclass(frozen=True)
class Rig:
    """The frames and joints of a simulated robot that the renderer and the sensors use.

    ``camera_frame`` is the optical frame the video is rendered from (on the robot, or a fixed frame
    of its URDF for a camera on a tripod); ``sensor_frame`` the wrist force-torque sensor's frame;
    ``finger_joint`` the prismatic finger joint the gripper state is read from, with
    ``gripper_thresholds`` (closed below, open above, m); the links whose names start with
    ``gripper_prefix`` make up the ``end_effector`` object box.
    """

    camera_frame: str
    sensor_frame: str
    ee_frame: str
    finger_joint: str
    gripper_thresholds: tuple[float, float]
    gripper_prefix: str = "gripper"


#: the bundled mobile manipulator with its head camera (bookshelf, handovers, ARMBench pick and place)
MOBILE_MANIPULATOR = Rig(camera_frame="head_camera_optical", sensor_frame="wrist_ft_link", ee_frame="end_effector",
                         finger_joint="gripper_left_finger_joint", gripper_thresholds=(0.006, 0.035))
CAMERA_FRAME = MOBILE_MANIPULATOR.camera_frame
SENSOR_FRAME = MOBILE_MANIPULATOR.sensor_frame
EE_FRAME = MOBILE_MANIPULATOR.ee_frame
FINGER_JOINT = MOBILE_MANIPULATOR.finger_joint
GRIPPER_THRESHOLDS = MOBILE_MANIPULATOR.gripper_thresholds  # closed below, open above (finger joint, m)


@dataclass
class ObjectTrack:
    """A solid whose pose is a function of time: ``poses(times) -> (T, 4, 4)``; ``visible(times) -> (T,) bool``."""

    solid: Solid
    poses: object  # Callable[[np.ndarray], np.ndarray]
    visible: object | None = None  # Callable[[np.ndarray], np.ndarray]


@dataclass
class Load:
    """What hangs on the wrist at given times: mass (T,), its centre (T, 3), contact force and point (T, 3)."""

    mass: np.ndarray
    com: np.ndarray
    force: np.ndarray
    point: np.ndarray


@dataclass
class Episode:
    """A scenario's plan for one trial (times in seconds)."""

    trajectory: JointTrajectory
    duration: float
    actions: list[tuple[str, float, float]]  # (action name, start, end)
    planes: list[TexturedPlane]
    static: list[Placed]
    tracks: list[ObjectTrack]
    load: object  # Callable[[np.ndarray], Load]
    outcome: str = "nominal"
    anomalies: list[tuple[float, float]] = field(default_factory=list)  # seconds, inclusive
    anomaly_frames: list[tuple[int, int]] | None = None  # set by a scenario when it labels by frames
    #: the failure's effect lasts (a dropped object stays on the floor): its anomalous frames run to the trial's end
    lasting: bool = False
    human_actions: list[tuple[str, float, float]] | None = None
    background: tuple[int, int, int] = (90, 90, 95)
    overlay: object | None = None  # Callable[[int, float, np.ndarray], bool]: draws on the image, True if drawn
    extras: object | None = None  # Callable[[float], list[Placed]]: solids rebuilt per frame (a walking person)
    events: dict = field(default_factory=dict)  # scenario facts kept in labels.extra
    rig: Rig = MOBILE_MANIPULATOR  # the robot's camera, sensor and gripper the episode is rendered with


class Kinematics:
    """Forward kinematics of a trajectory at arbitrary times, for scenarios and the renderer."""

    def __init__(self, robot: RobotModel, trajectory: JointTrajectory) -> None:
        self.robot = robot
        self.trajectory = trajectory

    def q(self, times: np.ndarray) -> np.ndarray:
        return self.robot.configurations(self.trajectory(times), self.trajectory.names)

    def poses(self, times: np.ndarray, frame: str) -> np.ndarray:
        fid = self.robot.frame_id(frame)
        qs = self.q(np.atleast_1d(times))
        out = np.empty((len(qs), 4, 4))
        for i, q in enumerate(qs):
            self.robot.forward(q)
            out[i] = self.robot.placement(fid)
        return out


def frame_clock(duration: float, fps: float, rng: np.random.Generator) -> np.ndarray:
    n = max(2, int(round(duration * fps)))
    jitter = rng.uniform(-0.15, 0.15, size=n) / fps
    jitter[0] = 0.0
    return np.arange(n) / fps + jitter


def render_episode(episode: Episode, task: TaskModel, robot: RobotModel, K: np.ndarray, width: int, height: int,
                   fps: float, rng: np.random.Generator, name: str = "trial",
                   keep_frames: bool = True, render: bool = True) -> tuple[Trial, np.ndarray | None]:
    """The Trial (frames attached in memory unless ``keep_frames`` is False) and its frames (M, H, W, 3) RGB.

    With ``render`` False no image is drawn (frames None) but every other
    array is the same as with it: the random draws do not depend on it.
    """
    kin = Kinematics(robot, episode.trajectory)
    rig = episode.rig
    frame_times = frame_clock(episode.duration, fps, rng)
    m = len(frame_times)
    end = float(frame_times[-1])
    joint_times = np.arange(0.0, end + 1e-9, 1.0 / JOINT_RATE)
    wrench_times = np.arange(0.0, end + 1e-9, 1.0 / WRENCH_RATE)

    names = episode.trajectory.names
    true_joints = episode.trajectory(joint_times)
    pos, vel = joint_readings(true_joints, joint_times, rng)

    # wrench from the load, in the sensor frame
    load: Load = episode.load(wrench_times)  # type: ignore[operator]
    sensor = kin.poses(wrench_times, rig.sensor_frame)
    # per-trial bias of an untared sensor, bounded so that the task YAMLs' force bounds keep their margins
    bias = np.r_[np.clip(rng.normal(0, 0.4, 3), -0.8, 0.8), np.clip(rng.normal(0, 0.03, 3), -0.06, 0.06)]
    wrench = wrench_readings(sensor, wrench_times, load.mass, load.com, load.force, load.point, rng, bias)

    # per-frame kinematics
    qf = kin.q(frame_times)
    cam_id = robot.frame_id(rig.camera_frame)
    geoms = robot.geometries
    geom_ids = [g.frame_id for g in geoms]
    robot_solids = [Solid(g.vertices, g.faces, np.tile(np.asarray(g.color) * 255, (len(g.faces), 1)),
                          "", NEAR_OBJECTS) for g in geoms]
    gripper_geoms = [i for i, g in enumerate(geoms) if g.link.startswith(rig.gripper_prefix)]
    camera_poses = np.empty((m, 4, 4))
    link_poses = np.empty((m, len(geoms), 4, 4))
    for i, q in enumerate(qf):
        robot.forward(q)
        camera_poses[i] = robot.placement(cam_id)
        for j, fid in enumerate(geom_ids):
            link_poses[i, j] = robot.placement(fid)

    track_poses = [t.poses(frame_times) for t in episode.tracks]  # type: ignore[operator]
    track_visible = [np.ones(m, bool) if t.visible is None else t.visible(frame_times)  # type: ignore[operator]
                     for t in episode.tracks]

    renderer = Renderer(K, width, height, light_dir=np.array([rng.uniform(-0.6, 0.2), rng.uniform(-0.5, 0.5), 0.9]),
                        ambient=rng.uniform(0.5, 0.62), diffuse=rng.uniform(0.4, 0.55))
    tint = np.array([rng.uniform(0.92, 1.08), 1.0, rng.uniform(0.9, 1.08)]) * rng.uniform(0.88, 1.1)
    # nuisance: a lighting flicker (not a failure)
    gain = np.ones(m)
    if rng.random() < 0.35:
        start = int(rng.integers(0, max(1, m - 8)))
        length = int(rng.integers(3, 8))
        gain[start:start + length] = rng.uniform(0.72, 0.88)
    # sensor noise: a small pool of uniform noise images, added and subtracted with random shifts per frame
    amp = int(rng.integers(4, 9))
    noise_pos = [rng.integers(0, amp, size=(height, width + 6, 3), dtype=np.uint8) for _ in range(3)]
    noise_neg = [rng.integers(0, amp, size=(height, width + 6, 3), dtype=np.uint8) for _ in range(3)]
    textures = [(p, p.texture) for p in episode.planes]
    tinted = [TexturedPlane(p.origin, p.u_axis, p.v_axis, p.size_u, p.size_v,
                            np.clip(tex.astype(np.float32) * tint, 0, 255).astype(np.uint8)) for p, tex in textures]

    frames = np.empty((m if render else 0, height, width, 3), dtype=np.uint8)
    named: dict[str, list[int]] = {}
    for k, t in enumerate(episode.tracks):
        if t.solid.name:
            named.setdefault(t.solid.name, []).append(k)
    static_named: dict[str, list[Placed]] = {}
    for p in episode.static:
        if p.solid.name:
            static_named.setdefault(p.solid.name, []).append(p)
    extras = [episode.extras(float(t)) if episode.extras is not None else [] for t in frame_times]  # type: ignore[operator]
    extra_names = sorted({p.solid.name for ex in extras for p in ex if p.solid.name})
    boxes = {n: np.full((m, 4), np.nan) for n in list(named) + list(static_named) + extra_names + ["end_effector"]}
    bg = np.array(episode.background, dtype=np.float64) * tint
    lut_cache: dict[float, np.ndarray] = {}
    offsets = np.c_[rng.integers(0, 3, size=(m, 1)), rng.integers(0, 7, size=(m, 1)), rng.integers(0, 3, size=(m, 1))]
    static_faces = FaceSet.of_placed(episode.static)
    static_verts = {n: np.concatenate([p.solid.vertices @ p.pose[:3, :3].T + p.pose[:3, 3] for p in ps])
                    for n, ps in static_named.items()}
    drawn = [s for s in robot_solids if s.faces]
    drawn_idx = [j for j, s in enumerate(robot_solids) if s.faces]
    parts = RigidParts(drawn + [t.solid for t in episode.tracks])
    fill = np.clip(bg, 0, 255).astype(np.uint8)

    def draw(i: int, w2c: np.ndarray) -> None:
        image = frames[i]
        image[:] = fill
        for plane in tinted:
            renderer.draw_plane(image, plane, w2c)
        poses = np.concatenate([link_poses[i, drawn_idx]] + [tp[i][None] for tp in track_poses]) \
            if track_poses else link_poses[i, drawn_idx]
        visible = np.ones(len(drawn) + len(track_visible), dtype=bool)
        for k, tv in enumerate(track_visible):
            visible[len(drawn) + k] = tv[i]
        faces = FaceSet.concat([static_faces, parts.at(poses, visible), FaceSet.of_placed(extras[i])])
        renderer.draw_faces(image, faces, w2c, tint)
        if episode.overlay is not None:
            episode.overlay(i, float(frame_times[i]), image)  # type: ignore[operator]
        if gain[i] != 1.0:
            g = round(float(gain[i]), 3)
            if g not in lut_cache:
                lut_cache[g] = np.clip(np.arange(256) * g, 0, 255).astype(np.uint8)
            cv2.LUT(image, lut_cache[g], dst=image)
        cv2.GaussianBlur(image, (3, 3), 0.6, dst=image)  # lens blur; also smooths the polygon edges
        a, b, c = offsets[i]
        cv2.add(image, noise_pos[a][:, b:b + width], dst=image)
        cv2.subtract(image, noise_neg[c][:, 6 - b:6 - b + width], dst=image)

    for i in range(m):
        w2c = np.linalg.inv(camera_poses[i])
        if render:
            draw(i, w2c)
        # ground-truth boxes
        for n, ks in named.items():
            boxes[n][i] = _union([solid_box_2d(episode.tracks[k].solid, track_poses[k][i], w2c, K, width, height)
                                  for k in ks if track_visible[k][i]])
        for n, verts in static_verts.items():
            boxes[n][i] = points_box_2d(verts @ w2c[:3, :3].T + w2c[:3, 3], K, width, height)
        for n in extra_names:
            boxes[n][i] = _union([solid_box_2d(p.solid, p.pose, w2c, K, width, height) for p in extras[i]
                                  if p.solid.name == n])
        pts = np.concatenate([geoms[j].vertices @ link_poses[i, j, :3, :3].T + link_poses[i, j, :3, 3]
                              for j in gripper_geoms])
        boxes["end_effector"][i] = points_box_2d(pts @ w2c[:3, :3].T + w2c[:3, 3], K, width, height)

    # timelines
    ids = {a.name: a.id for a in task.actions}
    segments = [(ids[n], t0, t1) for n, t0, t1 in episode.actions]
    actions = timeline_ids(frame_times, segments, segments[0][0])
    human = None
    if episode.human_actions is not None:
        hid = {h.name: h.id for h in task.human_actions}
        hseg = [(hid[n], t0, t1) for n, t0, t1 in episode.human_actions]
        human = timeline_ids(frame_times, hseg, hseg[0][0] if hseg else 0)

    finger_idx = names.index(rig.finger_joint)
    gripper = gripper_state(episode.trajectory(frame_times)[:, finger_idx], *rig.gripper_thresholds)

    if episode.anomaly_frames is not None:
        anomalies = list(episode.anomaly_frames)
    else:
        anomalies = [r for r in (interval_frames(frame_times, t0, t1) for t0, t1 in episode.anomalies) if r]
    if episode.lasting and anomalies:  # the world stays wrong from the first anomalous frame to the end
        anomalies = [(min(a for a, _ in anomalies), len(frame_times) - 1)]
    outcome_id = 0 if episode.outcome == "nominal" else task.failure_mode_by_name(episode.outcome).class_id  # type: ignore[union-attr]
    labels = Labels(outcome=outcome_id, outcome_name=episode.outcome, anomalies=anomalies,
                    extra={"simulated": True, "task": task.task, **episode.events})
    trial = Trial(
        name=name, frame_times=frame_times,
        frames=FrameSource.from_array(frames, describe=f"simulated {name}") if keep_frames and render else None,
        streams={JOINT_POSITIONS: Stream(joint_times, pos, names), JOINT_VELOCITIES: Stream(joint_times, vel, names),
                 WRENCH: Stream(wrench_times, wrench, WRENCH_AXES), GRIPPER: Stream(frame_times, gripper)},
        joint_names=tuple(names), actions=actions, human_actions=human, camera_poses=camera_poses,
        camera_info={"K": K.tolist(), "width": width, "height": height, "camera_frame": rig.camera_frame},
        object_boxes=boxes, labels=labels, task=task.task, robot=robot.name)
    return trial, frames if render else None


def _union(items: list[np.ndarray]) -> np.ndarray:
    valid = [b for b in items if np.all(np.isfinite(b))]
    if not valid:
        return np.full(4, np.nan)
    arr = np.stack(valid)
    return np.array([arr[:, 0].min(), arr[:, 1].min(), arr[:, 2].max(), arr[:, 3].max()])
