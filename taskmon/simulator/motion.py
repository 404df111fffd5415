"""Commanded joint trajectories and scripted object motion.

A trajectory is a list of keyframes (time, joint values by name); between
keyframes the joints follow a minimum-jerk profile, which is what a robot's
trajectory controller produces for a point-to-point move and gives smooth
velocities at the keyframes. Falling objects follow simple ballistic
scripts: exact ground truth matters more here than physical fidelity.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np


def min_jerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s ** 3 * (10 - 15 * s + 6 * s ** 2)


class JointTrajectory:
    """Keyframed joint positions over time, in the order of ``names``."""

    def __init__(self, names: Sequence[str], start: Mapping[str, float]) -> None:
        self.names = tuple(names)
        self._index = {n: i for i, n in enumerate(self.names)}
        first = np.zeros(len(self.names))
        for k, v in start.items():
            first[self._index[k]] = v
        self.times: list[float] = [0.0]
        self.values: list[np.ndarray] = [first]
        self.perturbations: list[tuple[float, float, np.ndarray, float, float]] = []
        self.overrides: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    @property
    def end_time(self) -> float:
        return self.times[-1]

    def value(self, name: str) -> float:
        """The joint's value at the last keyframe."""
        return float(self.values[-1][self._index[name]])

    def move(self, duration: float, **targets: float) -> float:
        """Append a keyframe ``duration`` seconds after the last one; unnamed joints hold. Returns its time."""
        values = self.values[-1].copy()
        for k, v in targets.items():
            values[self._index[k]] = v
        self.times.append(self.times[-1] + max(duration, 1e-3))
        self.values.append(values)
        return self.times[-1]

    def hold(self, duration: float) -> float:
        return self.move(duration)

    def perturb(self, start: float, duration: float, amplitude: Mapping[str, float], frequency: float = 2.0,
                decay: float = 4.0) -> None:
        """Add a damped oscillation (an external push) on top of the commanded motion."""
        amp = np.zeros(len(self.names))
        for k, v in amplitude.items():
            amp[self._index[k]] = v
        self.perturbations.append((start, duration, amp, frequency, decay))

    def override(self, names: Sequence[str], knot_times: Sequence[float], knot_values: Sequence[float]) -> None:
        """From ``knot_times[0]`` on, these joints follow the piecewise-linear knots instead of the keyframes.

        For events inside a move that must not disturb the other joints'
        profiles: fingers closing on a slipping object, for example.
        """
        for name in names:
            self.overrides[self._index[name]] = (np.asarray(knot_times, float), np.asarray(knot_values, float))

    def __call__(self, t: np.ndarray) -> np.ndarray:
        """(len(t), K) joint positions: commanded keyframes plus perturbations."""
        t = np.asarray(t, dtype=np.float64)
        kt = np.asarray(self.times)
        kv = np.stack(self.values)
        seg = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, len(kt) - 1)
        nxt = np.minimum(seg + 1, len(kt) - 1)
        span = np.maximum(kt[nxt] - kt[seg], 1e-9)
        s = np.where(nxt > seg, min_jerk((t - kt[seg]) / span), 0.0)
        out = kv[seg] + s[:, None] * (kv[nxt] - kv[seg])
        for start, duration, amp, freq, decay in self.perturbations:
            tau = t - start
            active = (tau >= 0) & (tau <= duration)
            rise = np.clip(tau / 0.08, 0, 1)
            wave = rise * np.exp(-decay * np.maximum(tau, 0)) * np.sin(2 * np.pi * freq * np.maximum(tau, 0) + 0.3)
            out += np.where(active, wave, 0.0)[:, None] * amp
        for j, (kt_o, kv_o) in self.overrides.items():
            after = t >= kt_o[0]
            out[after, j] = np.interp(t[after], kt_o, kv_o)
        return out


def interval_frames(frame_times: np.ndarray, t0: float, t1: float) -> tuple[int, int] | None:
    """Inclusive frame range of the frames with t0 <= time <= t1 (None if no frame falls inside)."""
    i0 = int(np.searchsorted(frame_times, t0, side="left"))
    i1 = int(np.searchsorted(frame_times, t1, side="right")) - 1
    if i0 > i1 or i0 >= len(frame_times):
        return None
    return i0, i1


def timeline_ids(frame_times: np.ndarray, segments: Sequence[tuple[int, float, float]], default: int) -> np.ndarray:
    """Per-frame ids from (id, start, end) segments (later segments win where they overlap)."""
    out = np.full(len(frame_times), default, dtype=np.int64)
    for ident, t0, t1 in segments:
        out[(frame_times >= t0) & (frame_times < t1)] = ident
    return out


def ballistic_fall(p0: np.ndarray, v0: np.ndarray, floor_z: float, tau: np.ndarray,
                   gravity: float = 9.81) -> tuple[np.ndarray, float]:
    """Positions (len(tau), 3) of a point falling from p0 with velocity v0, stopping at floor_z; and the landing time."""
    p0, v0 = np.asarray(p0, float), np.asarray(v0, float)
    # solve p0z + v0z T - g/2 T^2 = floor_z
    a, b, c = -gravity / 2, v0[2], p0[2] - floor_z
    land = float((-b - np.sqrt(max(b * b - 4 * a * c, 0.0))) / (2 * a)) if c > 0 else 0.0
    tt = np.clip(np.asarray(tau, float), 0.0, land)
    pos = p0 + tt[:, None] * v0
    pos[:, 2] = p0[2] + v0[2] * tt - gravity / 2 * tt ** 2
    return pos, land
