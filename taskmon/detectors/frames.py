"""The one loop over a trial's frames.

Every pass over frames (the streaming monitor, calibration, a detector
replaying its training trials, the benchmarks) turns an observation into a
:class:`FrameContext` the same way: ask the action tracker where the robot
is, start the frame in the feature cache, build the context, and end the
frame (so stateful features stay fed). :class:`FrameLoop` is that sequence;
:func:`replay_trial` drives it over a recorded trial and yields each
frame's context. The tracker of a recorded trial always gets the learned
action durations (:attr:`Detector.expected_durations`), so
``ActionState.progress`` is the same while fitting, calibrating and
monitoring.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from taskmon.features.cache import FeatureCache
from taskmon.features.store import trial_key
from taskmon.observation import ActionState, ActionTracker, Observation, observations_from_trial
from taskmon.task.model import TaskModel
from taskmon.tracking.timeline import tracker_for
from taskmon.trial.trial import Trial


@dataclass
class FrameContext:
    """Everything a detector may look at for one frame."""

    observation: Observation
    action: ActionState
    features: FeatureCache
    task: TaskModel
    trial_start: float = 0.0
    #: Folder where a detector may write files for the report (key frames, crops); None offline.
    #: A detector lists what it wrote in ``Score.details.artifacts`` as dicts with the fields of
    #: :class:`taskmon.report.model.Artifact`; the monitor copies them into the report.
    artifacts_dir: Path | None = None

    @property
    def time(self) -> float:
        return self.observation.time

    @property
    def index(self) -> int:
        return self.observation.index

    @property
    def frame(self) -> np.ndarray | None:
        return self.observation.frame


class FrameLoop:
    """Observation in, :class:`FrameContext` out: the per-frame sequence shared by every pass over frames.

    Call :meth:`track` (the action tracker's view of the observation),
    then :meth:`context` (starts the frame in the feature cache), let the
    detectors score, then :meth:`end_frame`. :meth:`step` does the first two
    at once for loops with nothing to do between them. A stream that is not
    numbered gets the trial start from its first observation.
    """

    def __init__(self, task: TaskModel, cache: FeatureCache, tracker: ActionTracker,
                 artifacts_dir: Path | None = None) -> None:
        self.task = task
        self.cache = cache
        self.tracker = tracker
        self.artifacts_dir = artifacts_dir
        self.trial_start: float | None = None

    def reset(self, trial_key: str | None = None) -> None:
        """A new trial starts: forget the features' history, the tracker's state and the start time.

        ``trial_key`` names a recorded trial, so that its feature values can be
        shared with other passes over it (inside a ``shared_features`` block).
        """
        self.cache.reset(trial_key)
        reset = getattr(self.tracker, "reset", None)
        if callable(reset):
            reset()
        self.trial_start = None

    def track(self, observation: Observation) -> ActionState:
        if self.trial_start is None:
            self.trial_start = float(observation.time)
        return self.tracker.update(observation)

    def context(self, observation: Observation, action: ActionState) -> FrameContext:
        self.cache.begin_frame(observation)
        return FrameContext(observation, action, self.cache, self.task,
                            self.trial_start if self.trial_start is not None else float(observation.time),
                            artifacts_dir=self.artifacts_dir)

    def step(self, observation: Observation) -> FrameContext:
        return self.context(observation, self.track(observation))

    def end_frame(self) -> None:
        self.cache.end_frame()

    def finish(self, n_frames: int | None = None) -> None:
        """The pass over a recorded trial ended after ``n_frames`` frames (keeps shared feature values)."""
        self.cache.finish_trial(n_frames)


def needs_frames(detectors: Iterable[object]) -> bool:
    """Decode video only when some detector looks at frames or at image features."""
    return any("video" in getattr(d, "modalities", ()) or bool(getattr(d, "features", ())) for d in detectors)


def replay_key(trial: Trial, with_frames: bool = True) -> str:
    """The key under which a replay of ``trial`` keeps its feature values in the store (and on disk)."""
    # frames or not are part of the key: a feature computed without video must not serve a pass with it
    return f"{trial_key(trial)}|{'frames' if with_frames else 'no-frames'}"


def replay_trial(task: TaskModel, trial: Trial, *, features: Iterable[str] = (), cache: FeatureCache | None = None,
                 expected_durations: Mapping[int, float] | None = None, tracker: ActionTracker | None = None,
                 with_frames: bool = True, on_start: Callable[[], object] | None = None) -> Iterator[FrameContext]:
    """Replay a recorded trial frame by frame; yield each frame's :class:`FrameContext`.

    ``features`` are the shared features to keep fed (or pass a ``cache``
    to share one between passes); the tracker is the trial's recorded
    timeline (marked predicted when a model made it) with the learned
    ``expected_durations``, unless ``tracker`` is given. ``on_start`` runs
    after the loop has been reset and before the first frame (detectors
    pass their ``reset``). The frame ends when the consumer asks for the
    next one, so a detector scores it while its features are current.
    """
    loop = FrameLoop(task, cache if cache is not None else FeatureCache(task, list(features)),
                     tracker if tracker is not None else tracker_for(task, trial, expected_durations))
    loop.reset(replay_key(trial, with_frames) if loop.cache.store is not None else None)
    if on_start is not None:
        on_start()
    for observation in observations_from_trial(trial, with_frames=with_frames):
        yield loop.step(observation)
        loop.end_frame()
    loop.finish(trial.n_frames)
