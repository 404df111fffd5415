"""Reading a task YAML signal name (``wrench.fz``, ``force``, ``joint.arm_1``...) from an observation.

A signal is a scalar the roboticist can put a bound on. Names follow the
task schema's vocabulary; this module turns one into a reader that takes an
:class:`~taskmon.observation.Observation` and returns a float (NaN
when the observation does not carry the stream, so a missing sensor is "no
opinion", never a violation).

``tare`` subtracts the reading at the start of the trial. For the force and
torque magnitudes the bias is removed from the vector before its norm is
taken: a force-torque sensor's offset is a vector, and subtracting
magnitudes would be physically wrong.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from taskmon.errors import TaskModelError
from taskmon.observation import Observation
from taskmon.trial.trial import WRENCH_AXES

#: Unit shown in the operator's sentences, per signal family.
_UNITS = {"force": "N", "torque": "N m", "f": "N", "t": "N m"}


@dataclass(frozen=True)
class SignalReader:
    """Reads one named signal; ``raw`` gives the untared vector or scalar for taring."""

    name: str
    unit: str
    modality: str
    raw: Callable[[Observation], np.ndarray | None]
    reduce: Callable[[np.ndarray], float]

    def value(self, observation: Observation, tare: np.ndarray | None = None) -> float:
        raw = self.raw(observation)
        if raw is None:
            return float("nan")
        raw = np.asarray(raw, dtype=np.float64)
        if tare is not None:
            raw = raw - tare
        if raw.size == 0 or not np.all(np.isfinite(raw)):
            return float("nan")
        return float(self.reduce(raw))

    def tare_value(self, observation: Observation) -> np.ndarray | None:
        """The untared reading to subtract later (None when missing or NaN)."""
        raw = self.raw(observation)
        if raw is None:
            return None
        raw = np.asarray(raw, dtype=np.float64)
        return raw.copy() if raw.size and np.all(np.isfinite(raw)) else None


def _scalar(x: np.ndarray) -> float:
    return float(np.asarray(x).reshape(-1)[0])


def _norm(x: np.ndarray) -> float:
    return float(np.linalg.norm(x))


def _wrench_part(lo: int, hi: int) -> Callable[[Observation], np.ndarray | None]:
    def read(obs: Observation) -> np.ndarray | None:
        if obs.wrench is None or len(obs.wrench) < hi:
            return None
        return np.asarray(obs.wrench[lo:hi], dtype=np.float64)

    return read


def _gripper(obs: Observation) -> np.ndarray | None:
    if obs.gripper is None or (isinstance(obs.gripper, float) and math.isnan(obs.gripper)):
        return None
    return np.array([obs.gripper], dtype=np.float64)


def _joint(joint: str, fallback_names: tuple[str, ...]) -> Callable[[Observation], np.ndarray | None]:
    def read(obs: Observation) -> np.ndarray | None:
        if obs.joint_positions is None:
            return None
        names = obs.joint_names or fallback_names
        try:
            index = names.index(joint)
        except ValueError:
            return None
        if index >= len(obs.joint_positions):
            return None
        return np.array([obs.joint_positions[index]], dtype=np.float64)

    return read


def _tactile(which: str) -> tuple[Callable[[Observation], np.ndarray | None], Callable[[np.ndarray], float]]:
    def read(obs: Observation) -> np.ndarray | None:
        return None if obs.tactile is None else np.asarray(obs.tactile, dtype=np.float64).reshape(-1)

    if which == "sum":
        return read, lambda x: float(np.sum(x))
    if which == "max":
        return read, lambda x: float(np.max(x))
    index = int(which)

    def read_one(obs: Observation) -> np.ndarray | None:
        values = read(obs)
        return None if values is None or index >= len(values) else values[index: index + 1]

    return read_one, _scalar


def signal_reader(signal: str, joint_names: tuple[str, ...] = ()) -> SignalReader:
    """A reader for a signal name of the task schema; TaskModelError for a name it cannot read."""
    if signal == "gripper":
        return SignalReader(signal, "", "gripper", _gripper, _scalar)
    if signal == "force":
        return SignalReader(signal, "N", "wrench", _wrench_part(0, 3), _norm)
    if signal == "torque":
        return SignalReader(signal, "N m", "wrench", _wrench_part(3, 6), _norm)
    family, _, member = signal.partition(".")
    if family == "wrench" and member in WRENCH_AXES:
        axis = WRENCH_AXES.index(member)
        return SignalReader(signal, _UNITS[member[0]], "wrench", _wrench_part(axis, axis + 1), _scalar)
    if family == "joint" and member:
        return SignalReader(signal, "", "joints", _joint(member, joint_names), _scalar)
    if family == "tactile" and (member in ("sum", "max") or member.isdigit()):
        read, reduce = _tactile(member)
        return SignalReader(signal, "", "tactile", read, reduce)
    raise TaskModelError(f"expectation signal {signal!r}: unknown signal (use gripper, force, torque, "
                         f"wrench.fx..tz, joint.<name>, tactile.sum|max|<index>)")


def format_value(value: float, unit: str) -> str:
    """A reading as an operator reads it: 2 decimals (3 significant for small values) and its unit."""
    if not math.isfinite(value):
        text = "missing"
    elif value != 0 and abs(value) < 0.1:
        text = f"{value:.3g}"
    else:
        text = f"{value:.2f}" if abs(value) < 100 else f"{value:.1f}"
    return f"{text} {unit}" if unit else text
