"""Proprioceptive sensors of the simulated robot: joint states, wrist wrench, gripper state.

The wrist force-torque sensor reads, in its own frame (``wrist_ft_link``:
x along the tool, z down when the gripper is level), the load hanging
from it: the held object's weight and inertia ``m (g - a)`` plus contact
forces (a shelf pushing back, a person pulling), plus a per-trial bias and
white noise, as a real sensor that was not tared does. Torques are the
moments of those forces about the sensor origin.

The gripper state follows the thesis (section 5.2): +0.5 closed (fingers
past the closed threshold: typically an empty grasp), 0 partially closed
(holding something), -0.5 open.
"""

from __future__ import annotations

import numpy as np

GRAVITY = np.array([0.0, 0.0, -9.81])


def gripper_state(finger: np.ndarray, closed_below: float, open_above: float) -> np.ndarray:
    """Thesis gripper state per sample from the finger joint position."""
    finger = np.asarray(finger, dtype=np.float64)
    return np.where(finger < closed_below, 0.5, np.where(finger > open_above, -0.5, 0.0))


def wrench_readings(sensor_poses: np.ndarray, times: np.ndarray, mass: np.ndarray, com_world: np.ndarray,
                    contact_force: np.ndarray, contact_point: np.ndarray, rng: np.random.Generator,
                    bias: np.ndarray, noise: tuple[float, float] = (0.12, 0.006)) -> np.ndarray:
    """(P, 6) wrench fx fy fz tx ty tz in the sensor frame.

    ``sensor_poses`` (P, 4, 4) in the base frame; ``mass`` (P,) of the held
    load with its centre ``com_world`` (P, 3); ``contact_force`` (P, 3) world
    forces applied to the tool at ``contact_point`` (P, 3).
    """
    dt = np.gradient(times)
    vel = np.gradient(com_world, axis=0) / dt[:, None]
    acc = np.gradient(vel, axis=0) / dt[:, None]
    acc = _smooth(acc, 5)
    load = mass[:, None] * (GRAVITY[None, :] - acc) + contact_force
    R = sensor_poses[:, :3, :3]
    origin = sensor_poses[:, :3, 3]
    f_s = np.einsum("pji,pj->pi", R, load)  # R^T f
    r_load = np.einsum("pji,pj->pi", R, np.where(mass[:, None] > 0, com_world - origin, 0.0))
    r_contact = np.einsum("pji,pj->pi", R, contact_point - origin)
    f_weight = np.einsum("pji,pj->pi", R, mass[:, None] * (GRAVITY[None, :] - acc))
    f_contact = f_s - f_weight
    torque = np.cross(r_load, f_weight) + np.cross(r_contact, f_contact)
    out = np.concatenate([f_s, torque], axis=1) + bias[None, :]
    out[:, :3] += rng.normal(0.0, noise[0], size=(len(times), 3))
    out[:, 3:] += rng.normal(0.0, noise[1], size=(len(times), 3))
    return out


def _smooth(x: np.ndarray, width: int) -> np.ndarray:
    kernel = np.ones(width) / width
    pad = width // 2
    padded = np.pad(x, ((pad, pad), (0, 0)), mode="edge")
    return np.stack([np.convolve(padded[:, k], kernel, mode="valid") for k in range(x.shape[1])], axis=1)


def joint_readings(true: np.ndarray, times: np.ndarray, rng: np.random.Generator,
                   noise: float = 2e-4) -> tuple[np.ndarray, np.ndarray]:
    """Measured joint positions (encoder noise) and velocities (differentiated, as drivers report them)."""
    pos = true + rng.normal(0.0, noise, size=true.shape)
    vel = np.gradient(true, axis=0) / np.gradient(times)[:, None] + rng.normal(0.0, noise * 20, size=true.shape)
    return pos, vel
