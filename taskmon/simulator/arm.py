"""Closed-form reaching for the bundled mobile manipulator's arm.

The simulator plans its trajectories in joint space from a few Cartesian
targets (where the book goes on the shelf, where the person's hand is).
The bundled arm is a pan joint followed by three pitch joints in one
vertical plane, so reaching a point with a given gripper pitch is the
classic two-link solution plus a wrist angle; the rolls stay at zero.
Geometry constants match ``taskmon/robot/urdf/mobile_manipulator.urdf``;
a test checks them against pinocchio's forward kinematics.
"""

from __future__ import annotations

import math

from taskmon.errors import TaskmonError

SHOULDER_X, SHOULDER_Y, SHOULDER_Z0 = 0.02, -0.20, 0.75  # shoulder-lift axis at torso lift 0
UPPER, FOREARM, WRIST_TO_EE = 0.34, 0.30, 0.18


def reach(x: float, y: float, z: float, torso: float, pitch: float = 0.0, elbow_up: bool = False,
          strict: bool = False) -> dict[str, float]:
    """Arm joint values putting the end effector at (x, y, z) (base frame), gripper pitched down by ``pitch``.

    Elbow down by default: the arm then stays below the head camera's line of sight to the gripper.
    A target slightly out of reach (a rare draw of the scene's variability) gets the arm stretched
    towards it instead of an error, unless ``strict``; the simulator's ground truth follows the
    arm's forward kinematics, so it stays exact either way.
    """
    sx, sy, sz = SHOULDER_X, SHOULDER_Y, SHOULDER_Z0 + torso
    pan = math.atan2(y - sy, x - sx)
    r = math.hypot(x - sx, y - sy)
    h = z - sz
    rw, hw = r - WRIST_TO_EE * math.cos(pitch), h + WRIST_TO_EE * math.sin(pitch)
    d = (rw * rw + hw * hw - UPPER ** 2 - FOREARM ** 2) / (2 * UPPER * FOREARM)
    if d > 1.0 or d < -1.0:
        if strict or d > 1.15 or d < -1.0:
            raise TaskmonError(f"simulator: target ({x:.2f}, {y:.2f}, {z:.2f}) is out of the arm's reach")
        d = 1.0 - 1e-9
    gamma = math.acos(d) * (1.0 if elbow_up else -1.0)  # elbow bend (positive: the forearm turns down)
    theta1 = math.atan2(hw, rw) + math.atan2(FOREARM * math.sin(gamma), UPPER + FOREARM * math.cos(gamma))
    return {
        "arm_shoulder_pan_joint": pan,
        "arm_shoulder_lift_joint": -theta1,
        "arm_elbow_joint": gamma,
        "arm_forearm_roll_joint": 0.0,
        "arm_wrist_pitch_joint": theta1 - gamma + pitch,
        "arm_wrist_roll_joint": 0.0,
    }


def look_at(x: float, y: float, z: float, torso: float) -> dict[str, float]:
    """Head pan and tilt pointing the camera at (x, y, z)."""
    # head tilt axis: torso origin (-0.10, 0, 0.30 + torso) + 0.68 up; camera 0.09 ahead, 0.03 up (small offsets)
    hx, hz = -0.10, 0.30 + torso + 0.68
    pan = math.atan2(y, x - hx)
    dist = math.hypot(x - hx, y)
    tilt = math.atan2(hz + 0.03 - z, dist - 0.09)
    return {"head_pan_joint": pan, "head_tilt_joint": tilt}
