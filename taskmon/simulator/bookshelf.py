"""Placing a book on a shelf (the Bookshelf dataset, thesis chapter 4).

The robot stands in front of a bookshelf against a wall, holding a book.
It approaches the target gap on the middle board (lifting its torso and
tilting its head, so the camera moves), pushes the book in (place), opens
the gripper (release) and pulls back (retract). Failures (thesis 4.2):

- ``book_falls``: the book is left too close to the board's edge and tips
  off the shelf after release, falling to the floor;
- ``books_disturbed``: the gap is too narrow; the book pushes the
  neighbouring books over;
- ``book_dropped``: the book slips out of the gripper during the approach;
- ``external_push``: someone bumps the robot: arm and head deviate from
  the commanded motion and oscillate back (the joint positions show it);
- ``camera_occluded``: a hand covers the camera for about a second.

Anomalous frames (Bookshelf annotation style): from the first frame where
the event is visible until its motion ends (the book lands, the books come
to rest, the oscillation has decayed below 5 %, the hand is gone).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from taskmon.robot.model import RobotModel
from taskmon.simulator.arm import look_at, reach
from taskmon.simulator.episode import EE_FRAME, FINGER_JOINT, Episode, Kinematics, Load, ObjectTrack
from taskmon.simulator.motion import JointTrajectory, ballistic_fall, min_jerk
from taskmon.simulator.render import Placed
from taskmon.simulator.shapes import axis_angle, translation
from taskmon.simulator.world import Shelf, fill_board, random_book

FAILURES = ("book_falls", "books_disturbed", "book_dropped", "external_push", "camera_occluded")
#: failures whose effect lasts to the end of the trial (labelled so; the task YAML says `persists: true`)
LASTING = ("book_falls", "books_disturbed", "book_dropped")
ACTIONS = ("approach", "place", "release", "retract")
FINGERS = (FINGER_JOINT, "gripper_right_finger_joint")
GRASP = translation(0.05, 0.0, 0.0)  # book centre in the end-effector frame
G = 9.81


def _fingers(value: float) -> dict[str, float]:
    return {FINGERS[0]: value, FINGERS[1]: value}


def _pivot_pose(T0: np.ndarray, pivot: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """T0 rotated by ``angle`` about a world axis through ``pivot``."""
    R = axis_angle(axis, angle)
    out = np.eye(4)
    out[:3, :3] = R @ T0[:3, :3]
    out[:3, 3] = R @ (T0[:3, 3] - pivot) + pivot
    return out


def plan(robot: RobotModel, rng: np.random.Generator, failure: str | None, K: np.ndarray, width: int,
         height: int) -> Episode:
    shelf = Shelf(front_x=float(rng.uniform(0.68, 0.72)), depth=0.30, width=float(rng.uniform(1.0, 1.2)),
                  board_z=[z + float(rng.uniform(-0.015, 0.015)) for z in (0.06, 0.46, 0.86, 1.26, 1.62)])
    board = shelf.board_z[2]
    book = random_book(rng, thick=(0.03, 0.045))
    mass = float(rng.uniform(0.35, 0.8))
    y_t = -0.20 + float(rng.uniform(-0.03, 0.03))  # in line with the shoulder: the book stays square
    x_c = shelf.front_x + 0.015 + book.depth / 2 + float(rng.uniform(0.0, 0.02))
    if failure == "book_falls":
        x_c = shelf.front_x - float(rng.uniform(0.005, 0.025))  # centre of mass beyond the board's edge
    z_c = board + book.height / 2 + 0.002
    margin_l, margin_r = float(rng.uniform(0.012, 0.025)), float(rng.uniform(0.012, 0.025))
    side = 1.0 if rng.random() < 0.5 else -1.0  # side of the disturbed neighbours (+y left)
    if failure == "books_disturbed":
        if side > 0:
            margin_l = -0.004
        else:
            margin_r = -0.004
    gap = (y_t - book.thickness / 2 - margin_r, y_t + book.thickness / 2 + margin_l)

    # -- commanded trajectory ---------------------------------------------------------------
    names = robot.joint_names
    torso0 = float(rng.uniform(0.02, 0.06))
    torso1 = torso0 + float(rng.uniform(0.08, 0.14))
    look = np.array([x_c + 0.05, y_t + 0.05, board + 0.12])
    tuck = (0.40 + float(rng.uniform(-0.02, 0.02)), -0.28, 0.82 + torso0 + float(rng.uniform(-0.02, 0.02)))
    ee_place = np.array([x_c - 0.05, y_t, z_c])
    ee_pre = ee_place + np.array([-0.16 + float(rng.uniform(-0.02, 0.02)), 0.0, 0.03])
    hold = book.thickness / 2
    start = {"torso_lift_joint": torso0, **reach(*tuck, torso0), **_fingers(hold),
             **look_at(*(look + [0.0, 0.0, 0.1]), torso0)}
    traj = JointTrajectory(names, start)
    traj.hold(float(rng.uniform(0.15, 0.35)))
    mid = (0.5 * (tuck[0] + ee_pre[0]), 0.5 * (tuck[1] + ee_pre[1]), ee_pre[2] + 0.06)
    torso_mid = 0.5 * (torso0 + torso1)
    traj.move(float(rng.uniform(0.8, 1.1)), torso_lift_joint=torso_mid, **reach(*mid, torso_mid),
              **look_at(*(look + [0, 0, 0.05]), torso_mid))
    t_app = traj.move(float(rng.uniform(0.7, 1.0)), torso_lift_joint=torso1, **reach(*ee_pre, torso1),
                      **look_at(*look, torso1))
    t_place = traj.move(float(rng.uniform(0.8, 1.1)), **reach(*ee_place, torso1))
    t_open0 = traj.hold(float(rng.uniform(0.05, 0.15)))
    t_rel = traj.move(float(rng.uniform(0.35, 0.5)), **_fingers(0.045))
    traj.move(float(rng.uniform(0.55, 0.75)), **reach(*ee_pre, torso1))
    traj.move(float(rng.uniform(0.8, 1.0)), torso_lift_joint=torso0 + 0.02, **reach(*tuck, torso0 + 0.02),
              **look_at(*(look + [0, 0, 0.1]), torso0 + 0.02))
    duration = traj.hold(float(rng.uniform(0.15, 0.3)))
    actions = [("approach", 0.0, t_app), ("place", t_app, t_place), ("release", t_place, t_rel),
               ("retract", t_rel, duration + 1.0)]

    kin = Kinematics(robot, traj)
    anomalies: list[tuple[float, float]] = []
    # where the book should end up: the front edge of the target board below it (base frame, m)
    events: dict = {"place_time": round(t_place, 4),
                    "board_edge": [round(shelf.front_x, 4), round(y_t, 4), round(board, 4)]}

    # -- failure events that change the trajectory -----------------------------------------------
    t_slip = math.inf
    if failure == "book_dropped":
        t_slip = float(rng.uniform(0.35, 0.8)) * t_app
        traj.override(FINGERS, [t_slip, t_slip + 0.15, t_open0, t_rel], [hold, 0.0, 0.0, 0.045])
    if failure == "external_push":
        t_push = float(rng.uniform(0.3, 0.8)) * t_app
        decay = float(rng.uniform(3.0, 4.0))
        s = 1.0 if rng.random() < 0.5 else -1.0
        traj.perturb(t_push, 2.0, {"arm_shoulder_pan_joint": s * float(rng.uniform(0.12, 0.2)),
                                   "arm_shoulder_lift_joint": float(rng.uniform(0.06, 0.1)),
                                   "arm_elbow_joint": -float(rng.uniform(0.05, 0.1)),
                                   "head_pan_joint": s * float(rng.uniform(0.05, 0.09)),
                                   "head_tilt_joint": float(rng.uniform(0.04, 0.07)),
                                   "torso_lift_joint": float(rng.uniform(0.005, 0.012))},
                     frequency=float(rng.uniform(1.5, 2.5)), decay=decay)
        anomalies.append((t_push, t_push + math.log(20) / decay))
        events["push_time"] = round(t_push, 4)

    # -- the held book ------------------------------------------------------------------------
    t_free = min(t_slip, t_open0 + 0.5 * (t_rel - t_open0))  # the gripper lets go
    T_rest = kin.poses(np.array([t_free]), EE_FRAME)[0] @ GRASP
    if failure != "book_dropped":  # resting on the board, square to it
        T_rest = np.eye(4)
        T_rest[:3, :3] = kin.poses(np.array([t_place]), EE_FRAME)[0][:3, :3]
        T_rest[:3, 3] = (x_c, y_t, z_c)
    fall: dict = {}
    if failure == "book_falls":
        t_tip = t_free + float(rng.uniform(0.05, 0.2))
        alpha = float(rng.uniform(25.0, 40.0))
        theta1 = 0.75
        tau1 = math.sqrt(2 * theta1 / alpha)
        pivot = np.array([shelf.front_x, 0.0, board])
        axis = np.array([0.0, -1.0, 0.0])  # top towards the robot (-x)
        T1 = _pivot_pose(T_rest, pivot, axis, theta1)
        omega = alpha * tau1
        r = T1[:3, 3] - pivot
        v1 = np.cross(axis * omega, r)
        _, land = ballistic_fall(T1[:3, 3], v1, book.thickness / 2 + 0.01, np.array([0.0]))
        fall = dict(t_tip=t_tip, alpha=alpha, tau1=tau1, pivot=pivot, axis=axis, T1=T1, omega=omega, v1=v1,
                    land=land)
        anomalies.append((t_tip, t_tip + tau1 + land))
        events["fall_time"] = round(t_tip, 4)
    if failure == "book_dropped":
        v0 = (kin.poses(np.array([t_slip + 0.01]), EE_FRAME)[0][:3, 3]
              - kin.poses(np.array([t_slip - 0.01]), EE_FRAME)[0][:3, 3]) / 0.02
        spin_axis = np.array([float(rng.normal()), float(rng.normal()), 0.0])
        spin = float(rng.uniform(3.0, 8.0))
        _, land = ballistic_fall(T_rest[:3, 3], v0, book.thickness / 2 + 0.01, np.array([0.0]))
        fall = dict(v0=v0, spin_axis=spin_axis, spin=spin, land=land)
        anomalies.append((t_slip, t_slip + land))
        events["drop_time"] = round(t_slip, 4)

    def book_poses(times: np.ndarray) -> np.ndarray:
        ee = kin.poses(times, EE_FRAME)
        out = ee @ GRASP
        for i, t in enumerate(times):
            if t < t_free:
                continue
            if failure == "book_falls" and t >= fall["t_tip"]:
                tau = t - fall["t_tip"]
                if tau < fall["tau1"]:
                    out[i] = _pivot_pose(T_rest, fall["pivot"], fall["axis"], 0.5 * fall["alpha"] * tau * tau)
                else:
                    tt = min(tau - fall["tau1"], fall["land"])
                    pos, _ = ballistic_fall(fall["T1"][:3, 3], fall["v1"], -1e9, np.array([tt]))
                    ang = min(0.75 + fall["omega"] * tt, math.pi / 2)
                    T = _pivot_pose(T_rest, fall["pivot"], fall["axis"], ang)
                    T[:3, 3] = pos[0]
                    out[i] = T
            elif failure == "book_dropped":
                tt = min(t - t_slip, fall["land"])
                pos, _ = ballistic_fall(T_rest[:3, 3], fall["v0"], -1e9, np.array([tt]))
                T = np.eye(4)
                T[:3, :3] = axis_angle(fall["spin_axis"], fall["spin"] * tt) @ T_rest[:3, :3]
                T[:3, 3] = pos[0]
                out[i] = T
            else:
                out[i] = T_rest
        return out

    tracks = [ObjectTrack(book.solid("book"), book_poses)]

    # -- the shelf and its books --------------------------------------------------------------
    static = shelf.solids(rng)
    for p in static:
        p.solid.name = "shelf"
    # The shelf fills the view (the floor is below it, the wall behind it): no room planes are drawn, the
    # background colour stands in for the wall around it; the books give the image its texture.
    planes: list = []
    static.append(shelf.back_panel_solid(rng))
    shelved = []
    for level, z in enumerate(shelf.board_z):
        if level in (2, 3):
            shelved += fill_board(rng, shelf, z, [gap] if level == 2 else [], fill=0.93)
    neighbours: list[tuple] = []
    if failure == "books_disturbed":
        on_side = [(b, T) for b, T in shelved if abs(T[2, 3] - (board + b.height / 2)) < 0.01
                   and (T[1, 3] - y_t) * side > 0]
        on_side.sort(key=lambda bt: abs(bt[1][1, 3] - y_t))
        n = int(rng.integers(2, 5))
        neighbours = on_side[:n]
        t_contact = t_app + float(rng.uniform(0.45, 0.65)) * (t_place - t_app)
        settle = float(rng.uniform(0.3, 0.5))
        finals = [float(rng.uniform(0.35, 0.6)) * (0.75 ** k) for k in range(n)]
        anomalies.append((t_contact, t_contact + settle + 0.05 * n + 0.15))
        events["contact_time"] = round(t_contact, 4)

        def leaning(k: int, b, T0: np.ndarray):
            pivot = np.array([T0[0, 3], T0[1, 3] + side * b.thickness / 2, board])
            axis = np.array([-side, 0.0, 0.0])  # tops fall away from the gap
            start_k = t_contact + 0.05 * k

            def poses(times: np.ndarray) -> np.ndarray:
                s = min_jerk((np.asarray(times) - start_k) / settle)
                return np.stack([_pivot_pose(T0, pivot, axis, finals[k] * v) for v in s])
            return poses

        for k, (b, T0) in enumerate(neighbours):
            tracks.append(ObjectTrack(b.solid("neighbour_books"), leaning(k, b, T0)))
    moved = {id(T) for _, T in neighbours}
    static += [Placed(b.solid(), T) for b, T in shelved if id(T) not in moved]

    # -- the wrist load ---------------------------------------------------------------------
    def load(times: np.ndarray) -> Load:
        held = np.clip((t_free + 0.1 - times) / 0.2, 0.0, 1.0) if math.isinf(t_slip) else (times < t_slip) * 1.0
        com = book_poses(times)[:, :3, 3]
        force = np.zeros((len(times), 3))
        # the board takes the book's weight as it is set down at the end of the place action
        support = np.clip((times - (t_place - 0.3 * (t_place - t_app))) / (0.3 * (t_place - t_app)), 0, 1)
        if math.isinf(t_slip):
            force[:, 2] += 0.8 * mass * G * support * held
            inserting = (times > t_app + 0.4 * (t_place - t_app)) & (times < t_place)
            force[inserting, 0] -= 0.5
        if failure == "books_disturbed":
            tau = times - events["contact_time"]
            force[:, 1] += side * float(rng.uniform(4.0, 7.0)) * np.clip(np.sin(np.pi * tau / 0.5), 0, None) * (
                (tau > 0) & (tau < 0.5))
        point = com.copy()
        return Load(mass * held, com, force, point)

    overlay = None
    if failure == "camera_occluded":
        t0 = float(rng.uniform(0.6, duration - 2.0))
        t1 = t0 + float(rng.uniform(0.8, 1.5))
        overlay = occluder(rng, t0, t1, width, height)
        anomalies.append((t0, t1))
        events["occlusion"] = [round(t0, 4), round(t1, 4)]

    return Episode(trajectory=traj, duration=duration, actions=actions, planes=planes, static=static,
                   tracks=tracks, load=load, outcome=failure or "nominal", anomalies=anomalies,
                   lasting=failure in LASTING,
                   background=(196, 190, 178), overlay=overlay, events=events)


def occluder(rng: np.random.Generator, t0: float, t1: float, width: int, height: int):
    """A hand over the lens from ``t0`` to ``t1``: dark, out of focus, sliding in from one side."""
    from_left = rng.random() < 0.5
    cover = float(rng.uniform(0.55, 0.85))
    skin = np.array([120, 85, 70]) * float(rng.uniform(0.5, 1.0))
    cy = float(rng.uniform(0.3, 0.7)) * height

    def draw(index: int, t: float, image: np.ndarray) -> bool:
        if not t0 <= t <= t1:
            return False
        ramp = min(1.0, (t - t0) / 0.25, (t1 - t) / 0.25)
        frac = 0.2 + (cover - 0.2) * max(ramp, 0.0)
        edge = frac * width
        cx = edge - 0.6 * width if from_left else width - edge + 0.6 * width
        alpha = np.zeros((height, width), dtype=np.float32)
        cv2.ellipse(alpha, (int(cx), int(cy)), (int(0.6 * width), int(0.75 * height)), 15, 0, 360, 1.0, -1)
        for k in range(4):  # fingers
            fy = int(cy - 0.45 * height + k * 0.2 * height)
            fx = int(edge + 0.12 * width) if from_left else int(width - edge - 0.12 * width)
            cv2.ellipse(alpha, (fx, fy), (int(0.16 * width), int(0.05 * height)), 0, 0, 360, 1.0, -1)
        cv2.GaussianBlur(alpha, (0, 0), 6.0, dst=alpha)
        shade = skin * (0.8 + 0.4 * np.linspace(0, 1, width, dtype=np.float32))[None, :, None]
        a = alpha[..., None]
        image[:] = (image * (1 - a) + shade * a).astype(np.uint8)
        return True

    return draw
