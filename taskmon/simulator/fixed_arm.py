"""Closed-form reaching for the bundled fixed-base arm (``bundled:fixed_arm``), and its rig.

The arm is a shoulder pan joint, then pitch joints (shoulder lift, elbow,
wrist pitch) in one vertical plane with roll joints between them (upper-arm
roll, forearm roll, wrist roll). With the upper-arm and forearm rolls at
zero, reaching a point with a given gripper pitch is the two-link solution
plus a wrist angle (as for the mobile manipulator's arm,
:mod:`taskmon.simulator.arm`); the wrist roll then turns the gripper about
its own axis, which with the gripper pointing down sets the yaw of the
grasp. Geometry constants match ``taskmon/robot/urdf/fixed_arm.urdf``; a
test checks them against pinocchio's forward kinematics.
"""

from __future__ import annotations

import math

from taskmon.errors import TaskmonError
from taskmon.simulator.episode import Rig

SHOULDER_Z = 0.333  # shoulder-lift axis above the mounting plate (base_link)
UPPER, FOREARM, WRIST_TO_EE = 0.40, 0.38, 0.20
DOWN = math.pi / 2  # gripper pitch pointing straight down

#: frames and joints of the fixed arm the simulator's renderer and sensors use
RIG = Rig(camera_frame="tripod_camera_optical", sensor_frame="wrist_ft_link", ee_frame="end_effector",
          finger_joint="gripper_left_finger_joint", gripper_thresholds=(0.006, 0.035))
FINGERS = (RIG.finger_joint, "gripper_right_finger_joint")


def reach(x: float, y: float, z: float, pitch: float = DOWN, yaw: float | None = None,
          strict: bool = False) -> dict[str, float]:
    """Joint values putting the end effector at (x, y, z) (base frame), gripper pitched down by ``pitch``.

    ``yaw`` (with the gripper pointing down): the world direction, about z, of the axis the fingers close
    along; None keeps the wrist roll at zero (fingers closing across the arm's plane). Elbow up, as
    Panda-like arms work over a table. A target slightly out of reach is reached stretched unless
    ``strict``; the simulator's ground truth follows forward kinematics, so it stays exact either way.
    """
    pan = math.atan2(y, x)
    r = math.hypot(x, y)
    h = z - SHOULDER_Z
    rw, hw = r - WRIST_TO_EE * math.cos(pitch), h + WRIST_TO_EE * math.sin(pitch)
    d = (rw * rw + hw * hw - UPPER ** 2 - FOREARM ** 2) / (2 * UPPER * FOREARM)
    if d > 1.0 or d < -1.0:
        if strict or d > 1.1 or d < -1.0:
            raise TaskmonError(f"simulator: target ({x:.2f}, {y:.2f}, {z:.2f}) is out of the fixed arm's reach")
        d = 1.0 - 1e-9
    gamma = math.acos(d)  # elbow bend, positive: the forearm turns down (elbow up)
    theta1 = math.atan2(hw, rw) + math.atan2(FOREARM * math.sin(gamma), UPPER + FOREARM * math.cos(gamma))
    roll = 0.0
    if yaw is not None:  # fingers' closing axis at roll 0 points at pan + pi/2; the roll turns it about -z
        roll = (pan + math.pi / 2 - yaw + math.pi / 2) % math.pi - math.pi / 2  # the nearer of the two solutions
    return {
        "shoulder_pan_joint": pan,
        "shoulder_lift_joint": -theta1,
        "upper_arm_roll_joint": 0.0,
        "elbow_joint": gamma,
        "forearm_roll_joint": 0.0,
        "wrist_pitch_joint": theta1 - gamma + pitch,
        "wrist_roll_joint": roll,
    }
