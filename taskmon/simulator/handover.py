"""Robot-to-human and human-to-robot handovers (the Handover Failure Detection dataset, thesis chapter 5).

A person stands in a living room in front of the robot. The robot's
actions follow HFD (Table A.5): idle, approach (the arm extends to the
handover pose; the torso lifts and the head turns, so the camera moves),
interact (the physical exchange), retract, post-idle. The person's actions
are annotated per frame with the HFD human action names (idle, approach,
interact, retract, post_idle, not_released, dropped).

Failures (thesis Table 5.1), all caused by the person:

- R2H: ``no_approach`` (the person never comes; the robot waits, times out
  and retracts with the object: a failure by *missing* motion),
  ``no_grasp`` (the person comes but does not take the object), ``drop``
  (the object falls from the person's hand right after the release);
- H2R: ``no_approach``, ``no_release`` (the person holds on while the robot
  retracts, pulling against it, until the robot lets go), ``drop`` (the
  object falls before the robot grasps it; the gripper closes on nothing).

Anomalous frames follow thesis section 4.4.2: for drop and no release the
frames of the human actions ``dropped`` and ``not_released``; for no
approach and no grasp from 2.5 s after the end of the robot's approach to
the end of its retract.
"""

from __future__ import annotations

import math

import numpy as np

from taskmon.robot.model import RobotModel
from taskmon.simulator.arm import look_at, reach
from taskmon.simulator.episode import EE_FRAME, FINGER_JOINT, Episode, Kinematics, Load, ObjectTrack
from taskmon.simulator.motion import JointTrajectory, ballistic_fall, min_jerk
from taskmon.simulator.render import Placed
from taskmon.simulator.shapes import FAR, FURNITURE, axis_angle, box, cylinder, pose, translation
from taskmon.simulator.world import Person, room, table

R2H_FAILURES = ("no_approach", "no_grasp", "drop")
#: failures whose effect lasts to the end of the trial (labelled so; the task YAML says `persists: true`)
LASTING = ("no_approach", "no_grasp", "drop")
H2R_FAILURES = ("no_approach", "no_release", "drop")
FINGERS = (FINGER_JOINT, "gripper_right_finger_joint")
HOLD = translation(0.035, 0.0, 0.0)  # object centre in the end-effector frame
G = 9.81
WAIT_THRESHOLD = 2.5  # thesis: anomalous from 2.5 s after the approach ends (no approach, no grasp)


def _fingers(v: float) -> dict[str, float]:
    return {FINGERS[0]: v, FINGERS[1]: v}


def _smooth_path(times: np.ndarray, knots: list[tuple[float, np.ndarray]]) -> np.ndarray:
    """(T, 3) positions through (time, point) knots with minimum-jerk segments, holding outside them."""
    kt = np.array([k[0] for k in knots])
    kp = np.stack([np.asarray(k[1], float) for k in knots])
    seg = np.clip(np.searchsorted(kt, times, side="right") - 1, 0, len(kt) - 1)
    nxt = np.minimum(seg + 1, len(kt) - 1)
    span = np.maximum(kt[nxt] - kt[seg], 1e-9)
    s = np.where(nxt > seg, min_jerk((times - kt[seg]) / span), 0.0)
    return kp[seg] + s[:, None] * (kp[nxt] - kp[seg])


def living_room(rng: np.random.Generator) -> tuple[list, list[Placed]]:
    planes = room(rng, wall_x=float(rng.uniform(3.0, 3.4)), floor="wood", half_width=2.4)
    static: list[Placed] = []
    sofa = np.array([rng.uniform(60, 160), rng.uniform(60, 120), rng.uniform(60, 140)])
    sx, sy = float(rng.uniform(2.5, 2.8)), float(rng.choice([-1.0, 1.0])) * float(rng.uniform(1.1, 1.5))
    static.append(Placed(box((0.8, 1.6, 0.45), sofa, "", FURNITURE), pose(sx, sy, 0.225)))
    static.append(Placed(box((0.25, 1.6, 0.5), sofa * 0.85, "", FURNITURE), pose(sx + 0.35, sy, 0.7)))
    static += table(rng, 1.6, 2.1, -sy - 0.4, -sy + 0.4, 0.45, (150, 110, 80))
    px, py = float(rng.uniform(2.6, 3.0)), -sy * 0.5
    static.append(Placed(cylinder(0.15, 0.35, (150, 90, 60), "", FURNITURE), pose(px, py, 0.175)))
    static.append(Placed(box((0.4, 0.4, 0.6), (50, 120, 50), "", FURNITURE), pose(px, py, 0.65, yaw=0.4)))
    return planes, static


def _walker(rng: np.random.Generator, duration: float):
    """A person crossing the far background (a nominal nuisance), or None."""
    if rng.random() >= 0.4:
        return None
    person = Person.random(rng)
    x = float(rng.uniform(2.5, 2.8))
    direction = 1.0 if rng.random() < 0.5 else -1.0
    speed = float(rng.uniform(0.8, 1.2))
    t0 = float(rng.uniform(0.0, max(duration - 3.0, 0.1)))

    def at(t: float) -> list[Placed]:
        y = -direction * 2.3 + direction * speed * (t - t0)
        if t < t0 or abs(y) > 2.3:
            return []
        return person.solids(x, y, None, facing=direction * math.pi / 2, phase=(t - t0) * speed * 6.0,
                             layer=FAR, name="", hand_name="")

    return at


def _object(rng: np.random.Generator):
    color = np.array([rng.uniform(40, 230), rng.uniform(40, 230), rng.uniform(40, 230)])
    width = float(rng.uniform(0.045, 0.06))
    if rng.random() < 0.5:
        solid = box((0.07, width, float(rng.uniform(0.14, 0.2))), color, "object",
                    face_colors={5: tuple(np.minimum(color * 1.3, 255))})
    else:
        solid = cylinder(width / 2, float(rng.uniform(0.16, 0.22)), color, "object")
    return solid, width, float(rng.uniform(0.3, 0.6))


def _plan(robot: RobotModel, rng: np.random.Generator, failure: str | None, direction: str) -> Episode:
    planes, static = living_room(rng)
    person = Person.random(rng)
    obj, width, mass = _object(rng)
    r2h = direction == "r2h"

    # -- robot trajectory ------------------------------------------------------------------
    names = robot.joint_names
    torso0 = float(rng.uniform(0.03, 0.08))
    torso1 = torso0 + float(rng.uniform(0.05, 0.1))
    handover = np.array([rng.uniform(0.64, 0.72), -0.14 + rng.uniform(-0.04, 0.04), rng.uniform(0.98, 1.06)])
    tuck = (0.40, -0.30, 0.84 + torso0)
    look0 = np.array([1.9, -0.1, 0.95])
    look1 = handover + np.array([0.35, 0.05, -0.15])  # hands and object, and the floor where it would fall
    hold = width / 2
    fingers0 = hold if r2h else 0.045
    traj = JointTrajectory(names, {"torso_lift_joint": torso0, **reach(*tuck, torso0), **_fingers(fingers0),
                                   **look_at(*look0, torso0)})
    t_idle = traj.hold(float(rng.uniform(0.6, 1.0)))
    t_app = traj.move(float(rng.uniform(1.3, 1.7)), torso_lift_joint=torso1, **reach(*handover, torso1),
                      **look_at(*look1, torso1))

    # -- the person -------------------------------------------------------------------------
    x_far = float(rng.uniform(2.1, 2.4))
    y_p = float(handover[1] + rng.uniform(0.0, 0.1))  # right shoulder (their +y side) just left of the gripper
    x_near = float(handover[0] + rng.uniform(0.42, 0.5))
    comes = failure != "no_approach"
    t_walk = t_idle + float(rng.uniform(0.0, 0.4))
    walk_time = float(rng.uniform(1.3, 1.6))
    t_arrive = t_walk + walk_time
    t_contact = max(t_app, t_arrive) + float(rng.uniform(0.1, 0.4))
    obj_at_handover = (np.eye(4) @ translation(*handover) @ HOLD)[:3, 3]

    human: list[tuple[str, float, float]] = []
    anomalies: list[tuple[float, float]] = []
    events: dict = {"direction": direction}
    waits = failure in ("no_approach", "no_grasp")  # R2H: the robot times out holding the object
    # robot interact / retract timing
    if r2h:
        if waits:
            t_int_end = t_app + float(rng.uniform(3.0, 3.5))  # times out, keeps the object
            t_open = math.inf
        else:
            t_open = t_contact + float(rng.uniform(0.4, 0.7))
            t_int_end = t_open + 0.35
        if math.isfinite(t_open):
            traj.move(t_open - t_app, **look_at(*look1, torso1))
            traj.move(0.3, **_fingers(0.045))
            traj.hold(t_int_end - traj.end_time)
        else:
            traj.hold(t_int_end - t_app)
        t_close, t_handoff = math.inf, t_open + 0.15
    else:
        if failure == "no_approach":
            t_close = t_app + float(rng.uniform(2.5, 2.9))
        else:
            t_close = t_contact + float(rng.uniform(0.3, 0.5))
        grip = 0.0 if failure in ("no_approach", "drop") else hold
        traj.hold(t_close - t_app)
        traj.move(0.3, **_fingers(grip))
        t_release_h = t_close + 0.3 + float(rng.uniform(0.1, 0.3))
        t_int_end = (t_release_h + float(rng.uniform(0.2, 0.4))) if failure in (None, "no_release") else \
            t_close + 0.3 + float(rng.uniform(0.2, 0.5))
        if failure == "no_approach":
            t_int_end = max(t_int_end, t_app + 3.0)
        traj.hold(max(t_int_end - traj.end_time, 0.01))
        t_open, t_handoff = math.inf, t_release_h
    t_int_end = traj.end_time
    ret_time = float(rng.uniform(1.2, 1.5))
    t_ret = traj.move(ret_time, torso_lift_joint=torso0, **reach(*tuck, torso0), **look_at(*look0, torso0))
    tug_open = math.inf
    if not r2h and failure == "no_release":
        tug_open = t_int_end + float(rng.uniform(0.7, 1.0))  # the robot gives up and lets go
        traj.override(FINGERS, [tug_open, tug_open + 0.3], [hold, 0.045])
    duration = traj.hold(float(rng.uniform(0.6, 1.0)))
    actions = [("idle", 0.0, t_idle), ("approach", t_idle, t_app), ("interact", t_app, t_int_end),
               ("retract", t_int_end, t_ret), ("post_idle", t_ret, duration + 1.0)]
    kin = Kinematics(robot, traj)

    # -- the person's plan: body position and right-hand target over time ----------------------
    in_hand = np.array([-0.06, 0.0, 0.0])  # object centre just in front of the palm (towards the robot)
    rest_offset = np.array([0.12, 0.0, -0.5])  # hand beside the hip, slightly forward (towards the robot: -x)
    # The person faces the robot (-x), so their right is +y: the body centre 0.2 m right of... y_p - 0.2.
    base_y = y_p - 0.2

    def shoulder(x: float) -> np.ndarray:
        return person.shoulder(x, base_y, side=-1.0, facing=math.pi)

    body_knots = [(0.0, np.array([x_far, base_y, 0.0])), (t_walk, np.array([x_far, base_y, 0.0]))]
    hand_knots: list[tuple[float, np.ndarray]] = []
    rest_far = shoulder(x_far) + np.array([-rest_offset[0], -0.02, rest_offset[2]])
    holding_pose = shoulder(x_far) + np.array([-0.28, -0.05, -0.3])  # H2R: object held in front of the body
    if not comes:
        body_knots.append((duration, np.array([x_far + float(rng.uniform(-0.05, 0.05)), base_y, 0.0])))
        start_hand = rest_far if r2h else holding_pose
        hand_knots = [(0.0, start_hand), (duration, start_hand)]
        human = [("idle", 0.0, duration + 1.0)]
        anomalies.append((t_app + WAIT_THRESHOLD, t_ret))
        t_leave = math.inf
    else:
        t_back = (t_int_end if r2h else max(t_handoff, t_int_end)) + float(rng.uniform(0.1, 0.3))
        if not r2h and failure == "no_release":
            t_back = tug_open + 0.35
        body_knots += [(t_arrive, np.array([x_near, base_y, 0.0]))]
        reach_start = t_arrive - 0.5
        start_hand = rest_far if r2h else holding_pose
        target = obj_at_handover + np.array([0.05, 0.0, 0.0])  # the hand meets the object from the person's side
        if failure == "no_grasp":
            target = target + np.array([0.07, 0.0, 0.1])  # hovers short of the object
        hand_knots = [(0.0, start_hand), (reach_start, start_hand)]
        near_rest = shoulder(x_near) + np.array([-0.12, -0.02, -0.5])
        hand_knots.append((t_contact, target))
        if not r2h and failure == "no_release":
            hand_knots.append((t_int_end, target))  # then follows the object (in the gripper) during the tug
            tug_end = kin.poses(np.array([tug_open + 0.15]), EE_FRAME)[0] @ HOLD
            hand_knots.append((tug_open + 0.15, tug_end[:3, 3] - in_hand))
            dx = float(obj_at_handover[0] - tug_end[0, 3])
            body_knots.append((tug_open, np.array([x_near - dx, base_y, 0.0])))
        else:
            hand_knots.append((t_back, target))
        t_leave = t_back + float(rng.uniform(0.9, 1.2))
        body_knots += [(t_back + 0.3, np.array([x_near, base_y, 0.0])),
                       (t_leave, np.array([x_far + float(rng.uniform(-0.1, 0.15)), base_y, 0.0])),
                       (duration + 1.0, np.array([x_far, base_y, 0.0]))]
        hand_knots += [(t_back + 0.6, near_rest), (duration + 1.0, near_rest)]
        h_int0 = t_contact if failure != "no_grasp" else math.nan
        if failure == "no_grasp":
            human = [("idle", 0.0, t_walk), ("approach", t_walk, t_back), ("retract", t_back, t_leave),
                     ("post_idle", t_leave, duration + 1.0)]
            anomalies.append((t_app + WAIT_THRESHOLD, t_ret))
        else:
            human = [("idle", 0.0, t_walk), ("approach", t_walk, h_int0)]
            h_int1 = (t_open + 0.3) if r2h else t_release_h
            if not r2h and failure == "no_release":
                h_int1 = t_int_end
            human.append(("interact", h_int0, h_int1))
            human += [("retract", h_int1, t_leave), ("post_idle", t_leave, duration + 1.0)]
        events["human_arrives"] = round(t_arrive, 4)

    # -- the object ---------------------------------------------------------------------------
    t_drop = math.inf
    if failure == "drop":
        if r2h:
            t_drop = t_open + float(rng.uniform(0.15, 0.4))
        else:
            t_drop = t_contact + float(rng.uniform(-0.6, 0.1))
        events["drop_time"] = round(t_drop, 4)
    spin = float(rng.uniform(4.0, 9.0))

    def hand_pos(times: np.ndarray) -> np.ndarray:
        times = np.asarray(times, float)
        out = _smooth_path(times, hand_knots)
        if not r2h and failure == "no_release":  # holding on: the hand goes where the gripper drags the object
            tugging = (times >= t_int_end) & (times < tug_open + 0.15)
            if tugging.any():
                out[tugging] = (kin.poses(times[tugging], EE_FRAME) @ HOLD)[:, :3, 3] - in_hand
        return out

    def body_pos(times: np.ndarray) -> np.ndarray:
        return _smooth_path(np.asarray(times, float), body_knots)

    def robot_holds(t: float) -> bool:
        if r2h:
            return t < t_handoff
        return failure in (None, "no_release") and t_handoff <= t < tug_open + 0.15

    fall_state: dict = {}

    def object_poses(times: np.ndarray) -> np.ndarray:
        times = np.asarray(times, float)
        ee = kin.poses(times, EE_FRAME) @ HOLD
        hp = hand_pos(times)
        out = np.empty((len(times), 4, 4))
        for i, t in enumerate(times):
            if t >= t_drop:
                if "p0" not in fall_state:
                    start = _held_pose(t_drop)
                    fall_state.update(p0=start[:3, 3], R0=start[:3, :3], axis=np.array([0.7, 0.4, 0.2]),
                                      spin=spin)
                    _, fall_state["land"] = ballistic_fall(fall_state["p0"], np.zeros(3), 0.04, np.array([0.0]))
                tt = min(t - t_drop, fall_state["land"])
                pos, _ = ballistic_fall(fall_state["p0"], np.zeros(3), -1e9, np.array([tt]))
                T = np.eye(4)
                T[:3, :3] = axis_angle(fall_state["axis"], fall_state["spin"] * tt) @ fall_state["R0"]
                T[:3, 3] = pos[0]
                out[i] = T
            elif robot_holds(t):
                out[i] = ee[i]
            else:
                out[i] = _hand_object(hp[i], ee[i])
        return out

    def _hand_object(hand: np.ndarray, ref: np.ndarray) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = ref[:3, :3] if np.isfinite(ref).all() else np.eye(3)
        T[:3, 3] = hand + in_hand
        return T

    def _held_pose(t: float) -> np.ndarray:
        ee = kin.poses(np.array([t]), EE_FRAME)[0] @ HOLD
        return ee if robot_holds(t) else _hand_object(hand_pos(np.array([t]))[0], ee)

    if failure == "drop":
        land_t = t_drop + ballistic_fall(_held_pose(t_drop)[:3, 3], np.zeros(3), 0.04, np.array([0.0]))[1]
        end = land_t + 0.3
        # the person's 'dropped' action covers the fall; their later actions shift after it
        new_human = []
        for name, a, b in human:
            if b <= t_drop:
                new_human.append((name, a, b))
            elif a < t_drop:
                new_human.append((name, a, t_drop))
        new_human.append(("dropped", t_drop, end))
        new_human += [(n, max(a, end), b) for n, a, b in human if b > end]
        human = new_human
        anomalies.append((t_drop, end))
    if not r2h and failure == "no_release":
        human = [(n, a, b) for n, a, b in human if n not in ("retract", "post_idle")]
        human += [("not_released", t_int_end, tug_open + 0.3), ("retract", tug_open + 0.3, t_leave),
                  ("post_idle", t_leave, duration + 1.0)]
        anomalies.append((t_int_end, tug_open + 0.3))
        events["tug"] = [round(t_int_end, 4), round(tug_open, 4)]

    def person_solids(t: float) -> list[Placed]:
        b = body_pos(np.array([t]))[0]
        walked = abs(b[0] - x_far)
        return person.solids(float(b[0]), float(b[1]), hand_pos(np.array([t]))[0], facing=math.pi,
                             phase=walked / 0.35 * math.pi, name="person", hand_name="hand")

    walker = _walker(rng, duration)

    def extras(t: float) -> list[Placed]:
        return person_solids(t) + (walker(t) if walker is not None else [])

    # -- wrist load ---------------------------------------------------------------------------
    pull = float(rng.uniform(3.0, 6.0))
    tug = float(rng.uniform(14.0, 22.0))

    def load(times: np.ndarray) -> Load:
        times = np.asarray(times, float)
        com = object_poses(times)[:, :3, 3]
        force = np.zeros((len(times), 3))
        if r2h:
            held = (times < t_open + 0.15).astype(float)
            if math.isfinite(t_open):
                grasp = np.clip((times - t_contact) / max(t_open - t_contact, 1e-3), 0, 1) * held
                force[:, 0] += pull * grasp  # the person pulls the object towards themselves (+x)
                force[:, 2] += 0.5 * mass * G * grasp  # and takes part of its weight
        else:
            held = ((times >= t_close + 0.15) & (times < tug_open + 0.15)).astype(float) \
                if failure in (None, "no_release") else np.zeros(len(times))
            shared = np.clip((t_handoff - times) / max(t_handoff - t_close, 1e-3), 0, 1) * held
            force[:, 2] += mass * G * shared  # the person still carries it until they let go
            if failure == "no_release":
                tau = times - t_int_end
                ramp = np.clip(tau / 0.3, 0, 1) * (times < tug_open + 0.15)
                force[:, 0] += tug * ramp * (1 + 0.15 * np.sin(2 * np.pi * 3 * np.maximum(tau, 0)))
        return Load(mass * held, com, force, com.copy())

    return Episode(trajectory=traj, duration=duration, actions=actions, planes=planes, static=static,
                   tracks=[ObjectTrack(obj, object_poses)], load=load, outcome=failure or "nominal",
                   anomalies=anomalies,
                   lasting=failure in LASTING, human_actions=human, background=(200, 196, 186), extras=extras,
                   events=events)


def plan_r2h(robot: RobotModel, rng: np.random.Generator, failure: str | None, K: np.ndarray, width: int,
             height: int) -> Episode:
    return _plan(robot, rng, failure, "r2h")


def plan_h2r(robot: RobotModel, rng: np.random.Generator, failure: str | None, K: np.ndarray, width: int,
             height: int) -> Episode:
    return _plan(robot, rng, failure, "h2r")
