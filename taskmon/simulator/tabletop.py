"""Table-top pick and place into a bin by a fixed-base arm, seen by a camera on a tripod.

The second simulated robot (``bundled:fixed_arm``): a 7-DOF arm bolted to a
work table picks a box-shaped item from the table and puts it into an open
bin beside it. The camera does not move with the robot: it stands on a
tripod in front of the table, about 1.8 m from the work area, and sees the
arm from outside (a fixed frame of the URDF, ``tripod_camera_optical``), so
every frame has the same camera pose and everything that moves in the image
is the arm, the item or a failure.

Actions: ``approach`` (above the item, the gripper turned to it), ``grasp``
(down and close the fingers), ``lift``, ``carry`` (over to the bin),
``place`` (lower into the bin), ``release`` (open) and ``retreat`` (up and
back to the ready pose). Failures:

- ``grasp_missed``: the gripper comes down beside the item (in front of or
  behind it) and the fingers close on nothing; the robot lifts and carries
  nothing, the item stays on the table;
- ``dropped``: the item slips out of the fingers while it is carried and falls
  onto the table, tipping onto its side;
- ``placed_beside``: the robot misjudges where the bin is and puts the item
  down on the table beside it; every sensor reads as in a nominal place,
  only the image shows it (an ``inside`` object expectation);
- ``collision``: something runs into the gripper while the item is carried
  (a person, a swinging cable): a sideways contact force on the wrist sensor
  for a third of a second or so and a damped oscillation of the arm on top
  of its commanded motion.

Ground truth follows the ARMBench-like pick and place
(:mod:`taskmon.simulator.pick_place`): a failure whose effect lasts (the
item is not in the bin) is anomalous from the moment it happens to the end
of the trial (``Episode.lasting``): ``grasp_missed`` from the moment the
closing fingers pass the item's width (where a grasp would have stopped),
``dropped`` from the slip, ``placed_beside`` from the touchdown beside the
bin. ``collision`` passes: from the contact until the oscillation has decayed
below 5 %.

Frames: the base frame is the arm's mounting plate on the table top (x over
the table, z up; the table top at z = 0, the floor at z = -0.75).
"""

from __future__ import annotations

import math

import numpy as np

from taskmon.robot.model import RobotModel
from taskmon.simulator import textures
from taskmon.simulator.episode import Episode, Kinematics, Load, ObjectTrack
from taskmon.simulator.fixed_arm import FINGERS, RIG, reach
from taskmon.simulator.motion import JointTrajectory, ballistic_fall, min_jerk
from taskmon.simulator.render import Placed, TexturedPlane
from taskmon.simulator.shapes import (
    FAR,
    FURNITURE,
    ROOM,
    axis_angle,
    box,
    open_box,
    pose,
    rot_y,
    translation,
)

FAILURES = ("grasp_missed", "dropped", "placed_beside", "collision")
#: failures whose effect lasts to the end of the trial (labelled so; the task YAML says `persists: true`)
LASTING = ("grasp_missed", "dropped", "placed_beside")
TABLE_H = 0.75  # table top above the floor; the base frame is on the table top
TABLE = (-0.35, 0.95, -0.85, 0.85)  # x0, x1, y0, y1 of the table top
BIN = (0.26, 0.24, 0.12)  # size x, y, height
BIN_WALL = 0.012
OPEN = 0.045  # finger joint, open
#: the item's centre in the end-effector frame (x along the tool, pointing down): 1 cm below the tool frame,
#: upright (its local z against the tool axis), its local y along the fingers' closing axis
HOLD = translation(0.01, 0.0, 0.0) @ rot_y(-math.pi / 2)
BESIDE_GAP = (0.04, 0.07)  # placed_beside: the item's near edge this far (m) from the bin's wall
MAX_RADIUS = 0.70  # farthest comfortable reach on the table (m from the arm's axis)


def _fingers(v: float) -> dict[str, float]:
    return {FINGERS[0]: v, FINGERS[1]: v}


def _lowered(placed: list[Placed]) -> list[Placed]:
    """Scenery built with the floor at z = 0, moved into the base frame (table top at z = 0)."""
    down = translation(0.0, 0.0, -TABLE_H)
    return [Placed(p.solid, down @ p.pose) for p in placed]


def workshop(rng: np.random.Generator) -> list[TexturedPlane]:
    """Floor, the wall behind the arm and the wall on its right, as seen from the tripod (base frame)."""
    floor_z, top = -TABLE_H, 2.6 - TABLE_H
    back_x, side_y, far_x, far_y = -float(rng.uniform(0.85, 1.0)), -float(rng.uniform(1.6, 1.8)), 2.6, 2.2
    X, Y, Z = np.eye(3)
    planes = [TexturedPlane(np.array([back_x, far_y, floor_z]), -Y, X, far_y - side_y, far_x - back_x,
                            textures.pick(rng, "tiled_floor")),
              TexturedPlane(np.array([back_x, far_y, top]), -Y, -Z, far_y - side_y, top - floor_z,
                            textures.pick(rng, "wallpaper")),
              TexturedPlane(np.array([back_x, side_y, top]), X, -Z, far_x - back_x, top - floor_z,
                            textures.pick(rng, "wallpaper"))]
    return planes


def work_table(rng: np.random.Generator) -> list[Placed]:
    """The table: its top drawn before everything standing on it, its legs before the top."""
    x0, x1, y0, y1 = TABLE
    tone = np.array((150, 152, 158)) * rng.uniform(0.85, 1.1)
    out = [Placed(box((x1 - x0, y1 - y0, 0.04), tone, "", FAR), pose((x0 + x1) / 2, (y0 + y1) / 2, TABLE_H - 0.02))]
    for x in (x0 + 0.05, x1 - 0.05):
        for y in (y0 + 0.05, y1 - 0.05):
            out.append(Placed(box((0.05, 0.05, TABLE_H - 0.04), tone * 0.55, "", ROOM), pose(x, y, (TABLE_H - 0.04) / 2)))
    return _lowered(out)


def _camera(robot: RobotModel) -> np.ndarray:
    return robot.frame_pose(robot.neutral(), RIG.camera_frame)


def plan(robot: RobotModel, rng: np.random.Generator, failure: str | None, K: np.ndarray, width: int,
         height: int) -> Episode:
    planes = workshop(rng)
    static: list[Placed] = work_table(rng)
    bin_c = np.array([0.43 + rng.uniform(-0.03, 0.03), -0.33 + rng.uniform(-0.03, 0.03), 0.0])
    bin_yaw = float(rng.uniform(-0.12, 0.12))
    bin_pose = pose(*bin_c, yaw=bin_yaw)
    tone = np.array((40, 120, 70)) * rng.uniform(0.8, 1.15)
    for solid, offset in open_box(BIN, BIN_WALL, tuple(tone), "bin", FURNITURE):
        static.append(Placed(solid, bin_pose @ offset))
    # clutter on the far left of the table: a tool case and a few boxes, never in the arm's way
    for _ in range(int(rng.integers(2, 4))):
        size = (float(rng.uniform(0.06, 0.14)), float(rng.uniform(0.06, 0.14)), float(rng.uniform(0.04, 0.12)))
        static.append(Placed(box(size, rng.uniform(50, 220, 3), "", FURNITURE),
                             pose(float(rng.uniform(-0.2, 0.15)), float(rng.uniform(0.45, 0.75)), size[2] / 2,
                                  yaw=float(rng.uniform(-1, 1)))))

    # the item: a box standing upright on the table
    grip = float(rng.uniform(0.045, 0.055))  # across the fingers (local y)
    depth = float(rng.uniform(0.05, 0.065))  # local x
    tall = float(rng.uniform(0.07, 0.09))  # local z
    colour = rng.uniform(60, 235, 3)
    mass = float(rng.uniform(0.3, 0.6))
    item = box((depth, grip, tall), colour, "object", face_colors={5: tuple(np.minimum(colour * 1.2, 255))})
    item_xy = np.array([0.50 + rng.uniform(-0.04, 0.04), 0.24 + rng.uniform(-0.04, 0.04)])
    item_yaw = float(rng.uniform(-0.5, 0.5))
    grasp_z = tall / 2 + HOLD[0, 3]  # the tool frame 1 cm above the item's centre
    grasp_pt = np.array([*item_xy, grasp_z])
    closing = item_yaw + math.pi / 2  # the fingers close along the item's local y

    # -- trajectory --------------------------------------------------------------------------
    names = robot.joint_names
    home = np.array([0.30 + rng.uniform(-0.02, 0.02), 0.02 + rng.uniform(-0.03, 0.03), 0.42])
    home_q = reach(*home, yaw=math.atan2(home[1], home[0]) + math.pi / 2)
    grasp_q = reach(*grasp_pt, yaw=closing)
    # the item at rest: exactly where the closed fingers hold it, on the table
    item_rest = robot.frame_pose(robot.configuration(grasp_q), RIG.ee_frame) @ HOLD
    aim = grasp_pt.copy()
    if failure == "grasp_missed":  # comes down beside the item, in front of or behind it (along its local x)
        along = item_rest[:3, 0]
        aim[:2] += float(rng.choice([-1, 1])) * (depth / 2 + float(rng.uniform(0.025, 0.04))) * along[:2]
    above_item = aim + np.array([0.0, 0.0, float(rng.uniform(0.11, 0.14))])
    lift = float(rng.uniform(0.16, 0.2))
    lifted = aim + np.array([0.0, 0.0, lift])
    bin_floor = BIN_WALL
    place_at = np.array([bin_c[0] + rng.uniform(-0.025, 0.025), bin_c[1] + rng.uniform(-0.025, 0.025),
                         bin_floor + grasp_z + 0.012])
    if failure == "placed_beside":  # the bin's pose was misjudged: the item goes down on the table beside it
        place_at = _beside(rng, bin_pose, robot, grip, depth, grasp_z)
    place_yaw = bin_yaw + math.pi / 2
    above_bin = place_at + np.array([0.0, 0.0, float(rng.uniform(0.17, 0.21))])
    mid = 0.5 * (lifted + above_bin) + np.array([-0.03, 0.0, 0.05])

    traj = JointTrajectory(names, {**home_q, **_fingers(OPEN)})
    traj.hold(float(rng.uniform(0.1, 0.3)))
    t_app = traj.move(float(rng.uniform(0.8, 1.0)), **reach(*above_item, yaw=closing))
    traj.move(float(rng.uniform(0.45, 0.6)), **reach(*aim, yaw=closing))
    t_close = traj.hold(0.05)
    closed = 0.0 if failure == "grasp_missed" else grip / 2
    t_grasp = traj.move(0.3, **_fingers(closed))
    t_lift = traj.move(float(rng.uniform(0.6, 0.75)), **reach(*lifted, yaw=closing))
    carry_yaw = 0.5 * (closing + place_yaw)
    traj.move(float(rng.uniform(0.5, 0.65)), **reach(*mid, yaw=carry_yaw))
    t_carry = traj.move(float(rng.uniform(0.5, 0.65)), **reach(*above_bin, yaw=place_yaw))
    t_place = traj.move(float(rng.uniform(0.6, 0.75)), **reach(*place_at, yaw=place_yaw))
    t_open = traj.hold(float(rng.uniform(0.05, 0.12)))
    traj.move(0.3, **_fingers(OPEN))
    t_release = traj.hold(float(rng.uniform(0.1, 0.2)))
    traj.move(float(rng.uniform(0.4, 0.5)), **reach(*(place_at + np.array([0.0, 0.0, 0.16])), yaw=place_yaw))
    traj.move(float(rng.uniform(0.7, 0.9)), **home_q)
    duration = traj.hold(float(rng.uniform(0.1, 0.3)))
    actions = [("approach", 0.0, t_app), ("grasp", t_app, t_grasp), ("lift", t_grasp, t_lift),
               ("carry", t_lift, t_carry), ("place", t_carry, t_place), ("release", t_place, t_release),
               ("retreat", t_release, duration + 1.0)]
    kin = Kinematics(robot, traj)

    def inside_bin(x: float, y: float, margin: float = 0.0) -> bool:
        local = np.linalg.inv(bin_pose) @ np.array([x, y, 0.0, 1.0])
        return abs(local[0]) < BIN[0] / 2 + margin and abs(local[1]) < BIN[1] / 2 + margin

    def floor_at(x: float, y: float) -> float:
        return bin_floor if inside_bin(x, y, -BIN_WALL) else 0.0

    events: dict = {}
    anomalies: list[tuple[float, float]] = []
    t_grab = t_close + 0.2  # the fingers hold the item from here on
    t_free = t_open + 0.1  # and let go here
    t_slip = math.inf
    carried_by = failure != "grasp_missed"
    if failure == "grasp_missed":  # anomalous from where a grasp would have stopped: the fingers pass the item
        ts = np.linspace(t_close, t_grasp, 61)
        finger = traj(ts)[:, names.index(FINGERS[0])]
        t_miss = float(ts[np.argmax(finger < grip / 2)])
        anomalies.append((t_miss, duration))
        events["miss_time"] = round(t_miss, 4)
    if failure == "dropped":
        frac = float(rng.uniform(0.1, 0.55))
        t_slip = t_lift + frac * (t_carry - t_lift)
        for _ in range(6):  # never drops into the bin (that would be a place)
            p = (kin.poses(np.array([t_slip]), RIG.ee_frame)[0] @ HOLD)[:3, 3]
            if not inside_bin(p[0], p[1], 0.08):
                break
            t_slip -= 0.1 * (t_carry - t_lift)
        traj.override(FINGERS, [t_slip, t_slip + 0.12, t_open, t_open + 0.3], [grip / 2, 0.0, 0.0, OPEN])
        anomalies.append((t_slip, duration))
        events["slip_time"] = round(t_slip, 4)
    if failure == "placed_beside":  # from the touchdown beside the bin to the end
        anomalies.append((t_place, duration))
        events["put_down_time"] = round(t_place, 4)
    push = None
    if failure == "collision":
        t_push = t_lift + float(rng.uniform(0.15, 0.6)) * (t_carry - t_lift)
        decay = float(rng.uniform(3.0, 4.0))
        s = 1.0 if rng.random() < 0.5 else -1.0
        traj.perturb(t_push, 2.0, {"shoulder_pan_joint": s * float(rng.uniform(0.08, 0.13)),
                                   "shoulder_lift_joint": float(rng.uniform(0.04, 0.07)),
                                   "elbow_joint": -float(rng.uniform(0.04, 0.07)),
                                   "wrist_pitch_joint": float(rng.uniform(0.03, 0.06))},
                     frequency=float(rng.uniform(1.5, 2.5)), decay=decay)
        pan = traj(np.array([t_push]))[0, names.index("shoulder_pan_joint")]
        direction = s * np.array([-math.sin(pan), math.cos(pan), 0.0])  # sideways, the way the arm is pushed
        push = (t_push, float(rng.uniform(0.3, 0.5)), float(rng.uniform(12.0, 20.0)) * direction)
        anomalies.append((t_push, t_push + math.log(20) / decay))
        events["push_time"] = round(t_push, 4)

    def falling(T0: np.ndarray, v0: np.ndarray, times: np.ndarray, t0: float, spin: float) -> np.ndarray:
        """Poses of the item dropped at t0 from T0 with velocity v0, tipping onto its side (local y up)."""
        p0 = T0[:3, 3]
        _, guess = ballistic_fall(p0, v0, grip / 2, np.array([0.0]))
        land_xy = p0[:2] + v0[:2] * guess
        _, land = ballistic_fall(p0, v0, floor_at(*land_xy) + grip / 2, np.array([0.0]))
        axis = T0[:3, 0]
        out = np.empty((len(times), 4, 4))
        for i, t in enumerate(times):
            tt = min(max(t - t0, 0.0), land)
            pos, _ = ballistic_fall(p0, v0, -1e9, np.array([tt]))
            s_ = min_jerk(np.array([tt / max(land, 1e-3)]))[0]
            T = np.eye(4)
            T[:3, :3] = axis_angle(axis, spin * s_) @ T0[:3, :3]
            T[:3, 3] = pos[0]
            out[i] = T
        return out

    spin = float(rng.choice([-1, 1])) * math.pi / 2

    def item_poses(times: np.ndarray) -> np.ndarray:
        times = np.asarray(times, float)
        ee = kin.poses(times, RIG.ee_frame) @ HOLD
        held = (times >= t_close) & (times < t_free) & (times < t_slip) & carried_by
        out = np.empty((len(times), 4, 4))
        fall = None
        if failure == "dropped":
            a = kin.poses(np.array([t_slip - 0.01, t_slip + 0.01]), RIG.ee_frame)
            v0 = (a[1, :3, 3] - a[0, :3, 3]) / 0.02
            fall = falling(kin.poses(np.array([t_slip]), RIG.ee_frame)[0] @ HOLD, v0, times, t_slip, spin)
        release = kin.poses(np.array([t_free]), RIG.ee_frame)[0] @ HOLD
        settled = release.copy()
        settled[:3, 3] = (release[0, 3], release[1, 3], floor_at(release[0, 3], release[1, 3]) + tall / 2)
        for i, t in enumerate(times):
            if held[i]:
                out[i] = ee[i]
            elif t < t_close or not carried_by:
                out[i] = item_rest
            elif t >= t_slip and fall is not None:
                out[i] = fall[i]
            else:  # released: drops the last centimetre onto the bin's floor (or the table)
                s_ = min_jerk(np.array([(t - t_free) / 0.12]))[0]
                T = release.copy()
                T[:3, 3] = (1 - s_) * release[:3, 3] + s_ * settled[:3, 3]
                out[i] = T
        return out

    tracks = [ObjectTrack(item, item_poses)]

    def load(times: np.ndarray) -> Load:
        times = np.asarray(times, float)
        com = item_poses(times)[:, :3, 3]
        held = ((times >= t_grab) & (times < t_free) & (times < t_slip)).astype(float) * float(carried_by)
        force = np.zeros((len(times), 3))
        touching = (times > t_close - 0.12) & (times < t_close + 0.08)
        force[touching, 2] += 1.5  # the fingertips brush the table as they close around the item
        point = kin.poses(times, RIG.ee_frame)[:, :3, 3]
        if push is not None:
            t0, length, f = push
            tau = (times - t0) / length
            bump = np.where((tau >= 0) & (tau <= 1), np.sin(np.pi * np.clip(tau, 0, 1)), 0.0)
            force += bump[:, None] * f[None, :]
        return Load(mass * held, com, force, point)

    return Episode(trajectory=traj, duration=duration, actions=actions, planes=planes, static=static,
                   tracks=tracks, load=load, outcome=failure or "nominal", anomalies=anomalies,
                   lasting=failure in LASTING, background=(200, 200, 204), events=events, rig=RIG)


def _beside(rng: np.random.Generator, bin_pose: np.ndarray, robot: RobotModel, grip: float, depth: float,
            grasp_z: float) -> np.ndarray:
    """Where the tool goes down in a ``placed_beside`` trial: on the table beside the bin, to its left or
    right as the tripod camera sees it (the side within reach)."""
    camera = _camera(robot)
    lateral = camera[:3, 0].copy()  # the image's x axis, on the table
    lateral[2] = 0.0
    lateral /= np.linalg.norm(lateral)
    bx, by = bin_pose[:3, 0], bin_pose[:3, 1]
    extent = abs(lateral @ bx) * BIN[0] / 2 + abs(lateral @ by) * BIN[1] / 2
    item = max(grip, depth) / 2
    gap = float(rng.uniform(*BESIDE_GAP))
    centre = bin_pose[:3, 3]
    sides = [1.0, -1.0] if rng.random() < 0.5 else [-1.0, 1.0]
    for side in sides:
        at = centre + side * (extent + gap + item) * lateral
        if math.hypot(at[0], at[1]) <= MAX_RADIUS:
            break
    return np.array([at[0], at[1], grasp_z + 0.012])

