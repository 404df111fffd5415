"""What the monitor sees at one instant, and where the robot is in its task.

This module is the vocabulary every layer above the trial shares (features,
tracking, detectors, the monitor): it imports only the trial layer below it.

An :class:`Observation` is one tick of the robot's senses: a camera frame
(optional) and the latest readings of each sensor stream, stamped with the
time they were read so the monitor can tell fresh inputs from stale ones.
Recorded trials replay as observations with the recorded clock
(:func:`observations_from_trial`), so the same code runs offline and online.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from taskmon.trial.trial import GRIPPER, JOINT_POSITIONS, JOINT_VELOCITIES, TACTILE, WRENCH, Trial


@dataclass
class Observation:
    """One tick of the robot's senses.

    ``time`` is the observation's clock in seconds (recorded or injected;
    the monitor never reads the wall clock). ``sensor_times`` gives, per
    stream name, the time of the reading included here, for staleness.
    ``action_id`` is the recorded current action when a timeline exists.
    """

    time: float
    index: int = 0
    frame: np.ndarray | None = None  # H x W x 3 uint8 RGB
    joint_positions: np.ndarray | None = None  # (K,)
    joint_velocities: np.ndarray | None = None
    wrench: np.ndarray | None = None  # (6,) fx fy fz tx ty tz
    gripper: float | None = None  # -0.5 open, 0 partial, +0.5 closed
    tactile: np.ndarray | None = None
    camera_pose: np.ndarray | None = None  # 4x4 camera pose in the robot base frame
    action_id: int | None = None
    object_boxes: dict[str, np.ndarray] = field(default_factory=dict)
    sensor_times: dict[str, float] = field(default_factory=dict)
    #: Names of the entries of ``joint_positions`` (the trial's joint names), for ``joint.<name>`` signals.
    joint_names: tuple[str, ...] = ()
    #: The robot body rendered at this frame (Bookshelf ``rendered_body/``), for the motion plugins' body mask.
    rendered_body: np.ndarray | None = None

    def value_of(self, stream: str) -> np.ndarray | float | None:
        return {
            JOINT_POSITIONS: self.joint_positions,
            JOINT_VELOCITIES: self.joint_velocities,
            WRENCH: self.wrench,
            GRIPPER: self.gripper,
            TACTILE: self.tactile,
        }.get(stream)


@dataclass
class ActionState:
    """The action the robot is executing now, as the action tracker knows it.

    ``progress`` is the elapsed fraction of the action when its expected
    duration is known (from nominal trials or the YAML's duration bounds),
    otherwise None. ``predicted`` marks actions inferred by a model rather
    than reported by the robot, with the model's ``confidence``.
    """

    id: int | None
    name: str | None
    start_time: float
    elapsed: float
    progress: float | None = None
    predicted: bool = False
    confidence: float | None = None
    index_in_trial: int = 0  # how many actions began before this one

    @property
    def known(self) -> bool:
        return self.id is not None


class ActionTracker(Protocol):
    """Anything that tells the monitor the current action: a recorded timeline, a behaviour tree, a predictor.

    ``update`` is called once per observation, in order; a tracker that
    keeps state between observations may also define ``reset()`` (a new
    trial starts).
    """

    def update(self, observation: Observation) -> ActionState: ...


def _stream_times(trial: Trial, stream: str) -> np.ndarray | None:
    """Per frame, the timestamp of the reading the resampling rule picks."""
    if stream not in trial.streams:
        return None
    times = trial.streams[stream].times
    idx = np.searchsorted(times, trial.frame_times, side="right") - 1
    out = np.full(len(trial.frame_times), np.nan)
    out[idx >= 0] = times[idx[idx >= 0]]
    return out


def observations_from_trial(trial: Trial, with_frames: bool = True, start: int = 0,
                            stop: int | None = None) -> Iterator[Observation]:
    """Replay a recorded trial as observations with the recorded clock."""
    per_frame = {name: trial.per_frame(name) for name in trial.streams}
    reading_times = {name: _stream_times(trial, name) for name in trial.streams}
    stop = trial.n_frames if stop is None else min(stop, trial.n_frames)
    for i in range(start, stop):
        def row(name: str, i: int = i) -> np.ndarray | None:
            values = per_frame.get(name)
            return None if values is None else values[i]

        gripper = row(GRIPPER)
        sensor_times = {name: float(t[i]) for name, t in reading_times.items() if t is not None}
        frame = trial.frames[i] if (with_frames and trial.frames is not None) else None
        if frame is not None:
            sensor_times["video"] = float(trial.frame_times[i])
        yield Observation(
            time=float(trial.frame_times[i]),
            index=i,
            frame=frame,
            joint_positions=row(JOINT_POSITIONS),
            joint_velocities=row(JOINT_VELOCITIES),
            wrench=row(WRENCH),
            gripper=None if gripper is None else float(gripper[0]),
            tactile=row(TACTILE),
            camera_pose=None if trial.camera_poses is None else trial.camera_poses[i],
            action_id=None if trial.actions is None else int(trial.actions[i]),
            object_boxes={k: v[i] for k, v in trial.object_boxes.items()},
            sensor_times=sensor_times,
            joint_names=tuple(trial.joint_names),
            rendered_body=(trial.rendered_body[i] if with_frames and trial.rendered_body is not None else None),
        )
