"""The per-frame feature vector an HMM sees, built the same way when fitting and when monitoring.

Which signals enter depends on the modalities the task declares: the six
wrench axes (optionally tared: the reading at the start of the trial is
subtracted, because a force-torque sensor's zero drifts between recording
days), the gripper state, joint velocities, and motion statistics of the
optical flow when the task has video and the ``flow`` feature is installed.
Each dimension is normalised with robust statistics of the training frames
(median and a MAD-based spread with a physical floor), so that a
near-constant training signal cannot turn sensor noise into an anomaly.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from taskmon.features.cache import FeatureCache
from taskmon.observation import Observation
from taskmon.trial.trial import WRENCH_AXES

#: Smallest spread per feature family, in the signal's own units (sensor noise level).
SCALE_FLOORS = {"wrench.f": 0.5, "wrench.t": 0.05, "hp.f": 0.3, "hp.t": 0.03, "gripper": 0.1,
                "joint_velocity": 0.02, "joint_speed": 0.02, "flow": 0.2}

#: Signal families a detector config may name in ``signals``.
FAMILIES = ("wrench", "wrench_hp", "gripper", "joint_velocities", "joint_speed", "flow")


@dataclass
class FeatureLayout:
    """Names of the feature dimensions and the sources they come from (fixed at fit time)."""

    names: list[str]
    joint_indices: list[int]  # indices into the observation's joint velocity vector
    families: list[str]  # the FAMILIES in use, in vector order
    hp_s: float = 0.2  # time constant of the high-pass (wrench_hp)

    def to_json(self) -> dict[str, Any]:
        return {"names": self.names, "joint_indices": self.joint_indices, "families": self.families,
                "hp_s": self.hp_s}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> FeatureLayout:
        return cls(list(data["names"]), [int(i) for i in data["joint_indices"]], list(data["families"]),
                   float(data.get("hp_s", 0.2)))

    @property
    def use_flow(self) -> bool:
        return "flow" in self.families

    def family(self, name: str) -> str:
        if name.startswith("wrench."):
            return "wrench.f" if name[7] == "f" else "wrench.t"
        if name.startswith("wrench_hp."):
            return "hp.f" if name[10] == "f" else "hp.t"
        if name == "joint_speed":
            return "joint_speed"
        if name.startswith("joint."):
            return "joint_velocity"
        if name.startswith("flow."):
            return "flow"
        return "gripper"


def flow_statistics(value: Any) -> np.ndarray | None:
    """Mean, 95th percentile and maximum magnitude of a dense flow field (H, W, 2); None otherwise.

    Accepts the field itself, a mapping with a ``flow`` entry, or an object with a ``flow``
    attribute (the motion plugin's FlowFrame), so the HMM needs no import of another plugin.
    """
    if isinstance(value, Mapping):
        value = value.get("flow")
    elif value is not None and not isinstance(value, np.ndarray):
        value = getattr(value, "flow", None)
    if not isinstance(value, np.ndarray) or value.ndim != 3 or value.shape[-1] != 2:
        return None
    magnitude = np.hypot(value[..., 0], value[..., 1])
    return np.array([magnitude.mean(), np.percentile(magnitude, 95), magnitude.max()])


class FrameFeatures:
    """Turns observations into raw (unnormalised) feature vectors; keeps the per-trial tare."""

    def __init__(self, layout: FeatureLayout, tare: bool, tare_s: float) -> None:
        self.layout = layout
        self.tare = tare
        self.tare_s = tare_s
        self.reset()

    def reset(self) -> None:
        self._first_time: float | None = None
        self._tare_sum = np.zeros(6)
        self._tare_n = 0
        self._tare_fixed = False
        self._ema: np.ndarray | None = None
        self._ema_time = 0.0

    def _high_pass(self, wrench: np.ndarray, t: float) -> np.ndarray:
        """Wrench minus its causal exponential average: keeps impacts, drops slow offsets between days."""
        if not np.all(np.isfinite(wrench)):
            return np.full(6, np.nan)
        if self._ema is None:
            self._ema = wrench.copy()
        else:
            a = 1.0 - np.exp(-max(t - self._ema_time, 0.0) / max(self.layout.hp_s, 1e-6))
            self._ema = self._ema + a * (wrench - self._ema)
        self._ema_time = t
        return wrench - self._ema

    def _tared(self, obs: Observation) -> np.ndarray:
        wrench = np.full(6, np.nan) if obs.wrench is None else np.asarray(obs.wrench, dtype=np.float64)[:6]
        if not self.tare:
            return wrench
        if self._first_time is None:
            self._first_time = obs.time
        if not self._tare_fixed and np.all(np.isfinite(wrench)):
            # Mean of the readings in the first tare_s seconds; until the window closes, the mean so
            # far (causal: a frame never uses readings from its future).
            self._tare_sum += wrench
            self._tare_n += 1
        if obs.time - self._first_time >= self.tare_s and self._tare_n > 0:
            self._tare_fixed = True
        if self._tare_n == 0:
            return wrench
        return wrench - self._tare_sum / self._tare_n

    def vector(self, obs: Observation, cache: FeatureCache | None = None) -> np.ndarray:
        parts: list[np.ndarray] = []
        families = self.layout.families
        if "wrench" in families or "wrench_hp" in families:
            tared = self._tared(obs)
            if "wrench" in families:
                parts.append(tared)
            if "wrench_hp" in families:
                parts.append(self._high_pass(tared, obs.time))
        if "gripper" in families:
            parts.append(np.array([np.nan if obs.gripper is None else float(obs.gripper)]))
        if "joint_velocities" in families or "joint_speed" in families:
            jv = obs.joint_velocities
            selected = (np.full(len(self.layout.joint_indices), np.nan) if jv is None
                        else np.asarray(jv, dtype=np.float64)[self.layout.joint_indices])
            if "joint_velocities" in families:
                parts.append(selected)
            if "joint_speed" in families:
                parts.append(np.array([float(np.linalg.norm(selected))]))
        if "flow" in families:
            stats = None
            if cache is not None:
                try:
                    stats = flow_statistics(cache.get("flow"))
                except Exception:  # noqa: BLE001 - a frame without flow (the first) has no statistics
                    stats = None
            parts.append(np.full(3, np.nan) if stats is None else stats)
        return np.concatenate(parts) if parts else np.zeros(0)


def choose_layout(task_modalities: Sequence[str], config: Mapping[str, Any], joint_names: Sequence[str],
                  joint_velocity_spread: np.ndarray | None, flow_available: bool) -> FeatureLayout:
    """Pick the feature dimensions from the task's modalities and the detector's config.

    ``config["signals"]`` names the families (see :data:`FAMILIES`);
    ``config["joints"]`` names the joints for joint velocities / speed,
    otherwise every joint whose velocity spread in training is at least a
    quarter of the largest (the arm that does the task, not sensor noise of
    the idle one).
    """
    from taskmon.errors import TaskmonError

    wanted = list(config.get("signals") or ["wrench", "wrench_hp", "gripper", "joint_speed", "flow"])
    unknown = [w for w in wanted if w not in FAMILIES]
    if unknown:
        raise TaskmonError(f"hmm config 'signals': unknown {unknown} (known: {list(FAMILIES)})")
    modalities = set(task_modalities)
    available = {"wrench": "wrench" in modalities, "wrench_hp": "wrench" in modalities,
                 "gripper": "gripper" in modalities, "flow": "video" in modalities and flow_available,
                 "joint_velocities": "joints" in modalities and bool(joint_names),
                 "joint_speed": "joints" in modalities and bool(joint_names)}
    families = [f for f in FAMILIES if f in wanted and available[f]]
    joint_indices: list[int] = []
    if "joint_velocities" in families or "joint_speed" in families:
        chosen = config.get("joints")
        if chosen:
            missing = [j for j in chosen if j not in joint_names]
            if missing:
                raise TaskmonError(f"hmm config 'joints': {missing} not among the trial's joints {list(joint_names)}")
            joint_indices = [list(joint_names).index(j) for j in chosen]
        elif joint_velocity_spread is not None and np.any(np.isfinite(joint_velocity_spread)):
            top = float(np.nanmax(joint_velocity_spread))
            joint_indices = [i for i, s in enumerate(joint_velocity_spread)
                             if np.isfinite(s) and s > 1e-3 and s >= 0.25 * top]
        if not joint_indices:
            families = [f for f in families if f not in ("joint_velocities", "joint_speed")]
    names: list[str] = []
    for f in families:
        if f == "wrench":
            names += [f"wrench.{a}" for a in WRENCH_AXES]
        elif f == "wrench_hp":
            names += [f"wrench_hp.{a}" for a in WRENCH_AXES]
        elif f == "gripper":
            names.append("gripper")
        elif f == "joint_velocities":
            names += [f"joint.{joint_names[i]}" for i in joint_indices]
        elif f == "joint_speed":
            names.append("joint_speed")
        elif f == "flow":
            names += ["flow.mean", "flow.p95", "flow.max"]
    return FeatureLayout(names, joint_indices, families, float(config.get("hp_s", 0.2)))


@dataclass
class Normaliser:
    """Robust z-scoring with training statistics: (x - median) / max(1.4826 MAD, floor)."""

    center: np.ndarray
    scale: np.ndarray
    clip: float = 50.0

    @classmethod
    def fit(cls, frames: np.ndarray, layout: FeatureLayout, clip: float = 50.0) -> Normaliser:
        frames = np.asarray(frames, dtype=np.float64)
        center = np.nanmedian(frames, axis=0)
        mad = 1.4826 * np.nanmedian(np.abs(frames - center), axis=0)
        std = np.nanstd(frames, axis=0)
        floors = np.array([SCALE_FLOORS[layout.family(n)] for n in layout.names])
        # MAD is zero for signals that are constant most of the time (the gripper); fall back on the spread.
        spread = np.where(mad > 0, np.maximum(mad, 0.5 * std), std)
        scale = np.maximum(np.nan_to_num(spread, nan=1.0), floors)
        return cls(np.nan_to_num(center), scale, clip)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        z = (np.asarray(x, dtype=np.float64) - self.center) / self.scale
        z = np.where(np.isfinite(z), z, 0.0)  # a missing reading says nothing: the training median
        return np.clip(z, -self.clip, self.clip)
