"""Warehouse pick and place between two containers (ARMBench, thesis chapter 6).

The robot stands at a work table with a source container on its left and a
destination container on its right (on a conveyor), looking down at both.
Actions follow the thesis (section 6.1.1): pick (reach into the source,
grasp, lift), move_destination, wait, place (lower, release), move_source.
The head turns to follow the gripper, so the camera moves.

The picked item is drawn as two halves and a lid (a packaged product), so
the failures come from the same geometry:

- ``slip``: the item slips out of the gripper during the transfer and falls
  onto the table or into a container;
- ``open``: the packaging opens (the lid on its upper end swings open) while carried;
- ``deconstruction``: the item comes apart; its lower half falls;
- ``empty_grasp``: the gripper closes beside the item and the robot carries
  nothing, the item staying in the source container;
- ``placed_beside``: the robot misjudges where the destination container is and
  puts the item down on the table beside it (in front of it or on its side
  towards the source): every sensor reads as in a nominal place, only the
  object boxes show it (an ``inside`` object expectation).

Anomalous frames follow the ARMBench annotation (the time the defect is
first visible): from that frame to the end of the trial, since the defect
stays in view; a misplaced item from the put-down (the gripper opening) to the end.
"""

from __future__ import annotations

import math

import numpy as np

from taskmon.robot.model import RobotModel
from taskmon.simulator.arm import SHOULDER_X, SHOULDER_Y, look_at, reach
from taskmon.simulator.episode import EE_FRAME, FINGER_JOINT, Episode, Kinematics, Load, ObjectTrack
from taskmon.simulator.motion import JointTrajectory, ballistic_fall, min_jerk
from taskmon.simulator.render import Placed
from taskmon.simulator.shapes import (
    FURNITURE,
    NEAR_OBJECTS,
    axis_angle,
    box,
    open_box,
    pose,
    rot_y,
    slerp_pose,
    translation,
)
from taskmon.simulator.world import room, table

FAILURES = ("slip", "open", "deconstruction", "empty_grasp", "placed_beside")
#: failures whose effect lasts to the end of the trial (labelled so; the task YAML says `persists: true`)
LASTING = ("slip", "open", "deconstruction", "empty_grasp", "placed_beside")
FINGERS = (FINGER_JOINT, "gripper_right_finger_joint")
TABLE_Z = 0.72
TOTE = (0.30, 0.28, 0.14)  # size x, y, height
DOWN = math.pi / 2  # an item lying in a container: its local x axis points down
PITCH = 0.9  # gripper pitch while picking and placing (tilted: reaches further than straight down)
CARRY = 0.35  # gripper pitch while carrying, lifted: the item hangs in front of the arm, in view


def _fingers(v: float) -> dict[str, float]:
    return {FINGERS[0]: v, FINGERS[1]: v}


def plan(robot: RobotModel, rng: np.random.Generator, failure: str | None, K: np.ndarray, width: int,
         height: int) -> Episode:
    planes = room(rng, wall_x=float(rng.uniform(1.6, 1.9)), floor="tiles", half_width=2.0)
    static: list[Placed] = table(rng, 0.27, 0.95, -0.75, 0.75, TABLE_Z, (120, 125, 130))
    src = np.array([0.62 + rng.uniform(-0.02, 0.02), 0.16 + rng.uniform(-0.02, 0.02), TABLE_Z])
    dst = np.array([0.62 + rng.uniform(-0.02, 0.02), -0.36 + rng.uniform(-0.02, 0.02), TABLE_Z + 0.02])
    # conveyor belt under the destination
    static.append(Placed(box((0.5, 0.42, 0.02), (45, 45, 50), "", FURNITURE), pose(dst[0], dst[1], TABLE_Z + 0.01)))
    for name, c, colour in (("source_container", src, (40, 90, 170)), ("destination_container", dst, (200, 120, 40))):
        tone = np.array(colour) * rng.uniform(0.8, 1.15)
        for solid, offset in open_box(TOTE, 0.012, tuple(tone), name, FURNITURE):
            static.append(Placed(solid, pose(*c) @ offset))
    # clutter in the source container
    for _ in range(int(rng.integers(2, 4))):
        sz = (float(rng.uniform(0.05, 0.1)), float(rng.uniform(0.05, 0.1)), float(rng.uniform(0.03, 0.06)))
        x = src[0] + rng.uniform(-0.09, 0.09)
        y = src[1] + rng.choice([-1, 1]) * rng.uniform(0.06, 0.09)
        static.append(Placed(box(sz, rng.uniform(60, 230, 3), "", NEAR_OBJECTS),
                             pose(x, y, TABLE_Z + 0.012 + sz[2] / 2, yaw=rng.uniform(-1, 1))))

    # the item: two halves along the gripper's z axis (up and down when carried: the upper end shows above
    # the wrist from the head camera) and a lid on the upper end
    length = float(rng.uniform(0.15, 0.19))  # along the gripper's z
    grip = float(rng.uniform(0.045, 0.06))  # across the fingers (gripper y)
    tall = float(rng.uniform(0.07, 0.09))  # along the gripper's x (vertical when it lies in a container)
    colour = rng.uniform(70, 230, 3)
    mass = float(rng.uniform(0.3, 0.6))
    part = float(rng.uniform(0.4, 0.6))  # mass fraction of the lower half
    upper = box((tall, grip, length / 2), colour, "object", face_colors={0: tuple(np.minimum(colour * 1.2, 255))})
    lower = box((tall, grip, length / 2), colour * 0.8, "object", face_colors={0: tuple(np.minimum(colour, 255))})
    lid = box((tall, grip, 0.005), np.minimum(colour * 1.3 + 30, 255), "object")
    reach_in = 0.02
    hold = translation(reach_in, 0.0, 0.0)  # item centre 2 cm beyond the fingertip centre
    up_off, low_off = translation(0, 0, length / 4), translation(0, 0, -length / 4)
    lid_hinge = translation(tall / 2, 0.0, length / 2 + 0.003)  # far edge of the upper end face
    yaw0 = float(rng.uniform(-0.3, 0.3))
    item_rest = pose(src[0] + rng.uniform(-0.03, 0.03), src[1] + rng.uniform(-0.03, 0.03),
                     TABLE_Z + 0.012 + tall / 2, yaw=yaw0) @ rot_y(DOWN)  # local x down

    # -- trajectory --------------------------------------------------------------------------
    names = robot.joint_names
    torso = float(rng.uniform(0.27, 0.31))
    pick_pt = item_rest[:3, 3].copy()
    aim = pick_pt.copy()
    if failure == "empty_grasp":
        aim[1] += float(rng.choice([-1, 1])) * float(rng.uniform(0.045, 0.06))  # closes beside the item
    def ee_for(centre: np.ndarray) -> np.ndarray:
        """End-effector position holding an item centred at ``centre`` (the gripper pitched by PITCH)."""
        d = np.asarray(centre[:2]) - np.array([SHOULDER_X, SHOULDER_Y])
        d = d / np.linalg.norm(d)
        return np.asarray(centre) - reach_in * np.array([math.cos(PITCH) * d[0], math.cos(PITCH) * d[1],
                                                         -math.sin(PITCH)])

    aim = ee_for(aim)
    above_src = aim + np.array([0.0, 0.0, 0.14])
    place_at = np.array([dst[0] + rng.uniform(-0.03, 0.03), dst[1] + rng.uniform(-0.03, 0.03),
                         dst[2] + 0.012 + tall / 2 + 0.03])
    if failure == "placed_beside":  # the container's pose was misjudged: the item goes down on the table beside it
        place_at = _beside(rng, dst, place_at, tall)
    place_pt = ee_for(place_at)
    above_dst = place_pt + np.array([0.0, 0.0, 0.12])
    gaze = np.array([0.12, 0.0, -0.12]) + rng.uniform(-0.02, 0.02, 3)

    def watch(target: np.ndarray) -> dict[str, float]:
        """The head follows the gripper: looks a little beyond and below it, at the container."""
        return look_at(*(np.asarray(target) + gaze), torso)
    start_pt = above_src + np.array([-0.04, -0.05, 0.05])
    traj = JointTrajectory(names, {"torso_lift_joint": torso, **reach(*start_pt, torso, PITCH), **_fingers(0.045),
                                   **watch(start_pt)})
    traj.hold(float(rng.uniform(0.1, 0.3)))
    traj.move(float(rng.uniform(0.4, 0.6)), **reach(*above_src, torso, PITCH), **watch(above_src))
    traj.move(float(rng.uniform(0.4, 0.6)), **reach(*aim, torso, PITCH), **watch(aim))
    t_close = traj.end_time
    closed = 0.0 if failure == "empty_grasp" else grip / 2
    traj.move(0.3, **_fingers(closed))
    t_lift0 = traj.end_time
    lift = float(rng.uniform(0.2, 0.24))
    lifted_src = aim + np.array([-0.08, 0.0, lift])
    lifted_dst = place_pt + np.array([-0.08, 0.0, lift])
    t_pick = traj.move(float(rng.uniform(0.45, 0.6)), **reach(*lifted_src, torso, CARRY), **watch(lifted_src))
    mid = 0.5 * (lifted_src + lifted_dst) + np.array([-0.02, 0.0, 0.03])
    traj.move(float(rng.uniform(0.5, 0.7)), **reach(*mid, torso, CARRY),
              **watch(mid))
    t_move = traj.move(float(rng.uniform(0.5, 0.7)), **reach(*lifted_dst, torso, CARRY),
                       **watch(lifted_dst))
    t_wait = traj.hold(float(rng.uniform(0.4, 0.8)))
    traj.move(float(rng.uniform(0.5, 0.7)), **reach(*place_pt, torso, PITCH), **watch(place_pt))
    t_open = traj.end_time
    t_place = traj.move(0.3, **_fingers(0.045))
    traj.move(float(rng.uniform(0.4, 0.5)), **reach(*above_dst, torso, PITCH), **watch(above_dst))
    traj.move(float(rng.uniform(0.8, 1.0)), **reach(*above_src, torso, PITCH),
              **watch(above_src))
    duration = traj.hold(float(rng.uniform(0.1, 0.3)))
    actions = [("pick", 0.0, t_pick), ("move_destination", t_pick, t_move), ("wait", t_move, t_wait),
               ("place", t_wait, t_place), ("move_source", t_place, duration + 1.0)]
    kin = Kinematics(robot, traj)

    events: dict = {}
    anomalies: list[tuple[float, float]] = []
    t_grab = t_close + 0.2  # the fingers hold the item from here on
    t_free = t_open + 0.1  # and let go here
    t_slip = t_part = t_lid = math.inf
    if failure == "slip":
        t_slip = t_pick + float(rng.uniform(0.3, 0.85)) * (t_move - t_pick)
        traj.override(FINGERS, [t_slip, t_slip + 0.12, t_open, t_place], [grip / 2, 0.0, 0.0, 0.045])
        anomalies.append((t_slip, duration))
        events["slip_time"] = round(t_slip, 4)
    if failure == "deconstruction":
        t_part = t_pick + float(rng.uniform(0.2, 0.9)) * (t_wait - t_pick)
        anomalies.append((t_part, duration))
        events["apart_time"] = round(t_part, 4)
    if failure == "open":
        t_lid = t_pick + float(rng.uniform(0.2, 0.9)) * (t_wait - t_pick)
        anomalies.append((t_lid, duration))
        events["open_time"] = round(t_lid, 4)
    if failure == "placed_beside":  # from the put-down on: the item lies beside the container to the end
        anomalies.append((t_open + 0.1, duration))
        events["put_down_time"] = round(t_open + 0.1, 4)
    if failure == "empty_grasp":
        anomalies.append((t_lift0 + 0.1, duration))
        events["lift_time"] = round(t_lift0, 4)

    def container_floor(x: float, y: float) -> float:
        for c in (src, dst):
            if abs(x - c[0]) < TOTE[0] / 2 - 0.01 and abs(y - c[1]) < TOTE[1] / 2 - 0.01:
                return float(c[2]) + 0.012
        return TABLE_Z

    def falling(T0: np.ndarray, v0: np.ndarray, half: float, times: np.ndarray, t0: float, spin: float
                ) -> np.ndarray:
        """Poses of a part dropped at t0 from T0 with velocity v0, landing flat (its local x vertical)."""
        p0 = T0[:3, 3]
        _, land_guess = ballistic_fall(p0, v0, TABLE_Z + half, np.array([0.0]))
        land_xy = p0[:2] + v0[:2] * land_guess
        floor = container_floor(*land_xy) + half
        _, land = ballistic_fall(p0, v0, floor, np.array([0.0]))
        out = np.empty((len(times), 4, 4))
        for i, t in enumerate(times):
            tt = min(max(t - t0, 0.0), land)
            pos, _ = ballistic_fall(p0, v0, -1e9, np.array([tt]))
            T = np.eye(4)
            s = min_jerk(np.array([tt / max(land, 1e-3)]))[0]
            T[:3, :3] = axis_angle(np.array([1.0, 0.0, 0.0]), spin * s) @ T0[:3, :3]
            T[:3, 3] = pos[0]
            out[i] = T
        return out

    def ee_vel(t: float) -> np.ndarray:
        a = kin.poses(np.array([t - 0.01, t + 0.01]), EE_FRAME)
        return (a[1, :3, 3] - a[0, :3, 3]) / 0.02

    def item_poses(times: np.ndarray) -> np.ndarray:
        """Pose of the item's centre."""
        times = np.asarray(times, float)
        ee = kin.poses(times, EE_FRAME) @ hold
        out = np.empty((len(times), 4, 4))
        carried = (times >= t_close) & (times < t_free) & (failure != "empty_grasp")
        carried &= times < t_slip
        release_pose = kin.poses(np.array([t_free]), EE_FRAME)[0] @ hold
        settle = _settled(release_pose, container_floor, tall)
        for i, t in enumerate(times):
            if carried[i] and t < t_grab + 0.25:  # the item turns into the fingers as they close and lift
                out[i] = slerp_pose(item_rest, ee[i], float(min_jerk(np.array([(t - t_close) / 0.45]))[0]))
            elif carried[i]:
                out[i] = ee[i]
            elif t < t_close or failure == "empty_grasp":
                out[i] = item_rest
            elif t >= t_slip:
                out[i] = slip_poses[i] if slip_poses is not None else item_rest
            else:  # released into the destination: drops the last few centimetres and lies flat
                s = min_jerk(np.array([(t - t_free) / 0.15]))[0]
                T = np.eye(4)
                T[:3, 3] = (1 - s) * release_pose[:3, 3] + s * settle[:3, 3]
                T[:3, :3] = release_pose[:3, :3] if s < 0.5 else settle[:3, :3]
                out[i] = T
        return out

    slip_poses = None

    def item(times: np.ndarray) -> np.ndarray:
        nonlocal slip_poses
        times = np.asarray(times, float)
        if failure == "slip":
            T0 = kin.poses(np.array([t_slip]), EE_FRAME)[0] @ hold
            slip_poses = falling(T0, ee_vel(t_slip), tall / 2, times, t_slip, 1.2)
        return item_poses(times)

    def upper_poses(times: np.ndarray) -> np.ndarray:
        return item(times) @ up_off

    def lower_poses(times: np.ndarray) -> np.ndarray:
        base = item(times) @ low_off
        if failure == "deconstruction":
            T0 = (kin.poses(np.array([t_part]), EE_FRAME)[0] @ hold) @ low_off
            fall = falling(T0, ee_vel(t_part), tall / 2, times, t_part, 0.9)
            later = np.asarray(times) >= t_part
            base[later] = fall[later]
        return base

    def lid_poses(times: np.ndarray) -> np.ndarray:
        times = np.asarray(times, float)
        body = upper_poses(times) @ translation(0.0, 0.0, -length / 4)  # the item's centre frame
        # swing open about the hinge (the lower half's far edge), flapping with the motion
        angle = np.where(times >= t_lid, 1.9 * min_jerk((times - t_lid) / 0.4)
                         + 0.15 * np.sin(9 * np.maximum(times - t_lid, 0)) * (times >= t_lid), 0.0)
        out = np.empty((len(times), 4, 4))
        for i in range(len(times)):
            hinge = body[i] @ lid_hinge
            out[i] = hinge @ rot_y(angle[i]) @ translation(-tall / 2, 0.0, 0.0)
        return out

    tracks = [ObjectTrack(upper, upper_poses), ObjectTrack(lower, lower_poses), ObjectTrack(lid, lid_poses)]

    def load(times: np.ndarray) -> Load:
        times = np.asarray(times, float)
        com = item(times)[:, :3, 3]
        held = ((times >= t_grab) & (times < t_free) & (times < t_slip)).astype(float)
        if failure == "empty_grasp":
            held[:] = 0.0
        m = mass * held
        if failure == "deconstruction":
            m = np.where(times >= t_part, m * (1 - part), m)
        force = np.zeros((len(times), 3))
        pressing = (times > t_close - 0.15) & (times < t_close + 0.1)
        force[pressing, 2] += 2.0  # the fingertips touch down in the container
        return Load(m, com, force, com.copy())

    return Episode(trajectory=traj, duration=duration, actions=actions, planes=planes, static=static,
                   tracks=tracks, load=load, outcome=failure or "nominal", anomalies=anomalies,
                   lasting=failure in LASTING,
                   background=(170, 172, 176), events=events)


BESIDE_GAP = (0.05, 0.08)  # placed_beside: the item's near edge this far (m) from the container's wall


def _beside(rng: np.random.Generator, dst: np.ndarray, place_at: np.ndarray, tall: float) -> np.ndarray:
    """Where the item goes down in a ``placed_beside`` trial: on the table, in front of the destination
    container (towards the robot) or on its side towards the source container."""
    out = place_at.copy()
    gap = float(rng.uniform(*BESIDE_GAP))
    if rng.random() < 0.5:
        out[0] = dst[0] - TOTE[0] / 2 - gap - 0.05
    else:
        out[1] = dst[1] + TOTE[1] / 2 + gap + 0.05
    out[2] = TABLE_Z + tall / 2 + 0.03
    return out


def _settled(release: np.ndarray, floor, tall: float) -> np.ndarray:
    """Where a released item comes to rest: below the release point, lying with its local x vertical."""
    T = np.eye(4)
    x = release[:3, 0]
    yaw = math.atan2(release[1, 2], release[0, 2])
    T[:3, :3] = (pose(0, 0, 0, yaw=yaw) @ rot_y(DOWN))[:3, :3] if abs(x[2]) > 0.7 else release[:3, :3]
    p = release[:3, 3]
    T[:3, 3] = (p[0], p[1], floor(p[0], p[1]) + tall / 2)
    return T
