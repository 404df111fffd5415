"""Action tracking from a recorded timeline (``robot_actions`` per frame).

The tracker turns the per-observation action id into an :class:`ActionState`
with start time, elapsed time and progress. Progress is elapsed time over
the action's expected duration: learned from nominal trials when given
(``expected_durations``), else the middle of the YAML's duration bounds.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from taskmon.observation import ActionState, ActionTracker, Observation
from taskmon.task.model import TaskModel
from taskmon.trial.trial import Trial


def expected_duration(task: TaskModel, action_id: int, learned: Mapping[int, float] | None = None) -> float | None:
    if learned and action_id in learned:
        return float(learned[action_id])
    action = task.action_by_id(action_id)
    if action is None or action.duration.max is None:
        return None
    return 0.5 * (action.duration.min + action.duration.max)


class TimelineTracker:
    """Follows the recorded action id of each observation."""

    def __init__(self, task: TaskModel, expected_durations: Mapping[int, float] | None = None) -> None:
        self.task = task
        self.expected_durations = dict(expected_durations or {})
        self.reset()

    def reset(self) -> None:
        self._current: int | None = None
        self._start = 0.0
        self._count = 0

    def update(self, observation: Observation) -> ActionState:
        action_id = observation.action_id
        if action_id != self._current:
            if self._current is not None:
                self._count += 1
            self._current = action_id
            self._start = observation.time
        elapsed = observation.time - self._start
        if action_id is None:
            return ActionState(id=None, name=None, start_time=self._start, elapsed=elapsed,
                               index_in_trial=self._count)
        action = self.task.action_by_id(action_id)
        expected = expected_duration(self.task, action_id, self.expected_durations)
        progress = None if not expected else min(elapsed / expected, 1.5)
        return ActionState(id=action_id, name=action.name if action else f"action_{action_id}",
                           start_time=self._start, elapsed=elapsed, progress=progress,
                           index_in_trial=self._count)


class PredictedTimelineTracker:
    """The recorded-timeline tracker for a timeline a model predicted: marks actions as predicted.

    The per-frame confidence comes from ``trial.action_confidence`` (looked
    up by the observation's index) and is averaged per action in the report.
    """

    def __init__(self, task: TaskModel, confidence: np.ndarray | None,
                 expected_durations: Mapping[int, float] | None = None) -> None:
        self._timeline = TimelineTracker(task, expected_durations)
        self._confidence = None if confidence is None else np.asarray(confidence, dtype=np.float64)

    def reset(self) -> None:
        self._timeline.reset()

    def update(self, observation: Observation) -> ActionState:
        state = self._timeline.update(observation)
        state.predicted = True
        if self._confidence is not None and 0 <= observation.index < len(self._confidence):
            state.confidence = float(self._confidence[observation.index])
        return state


def tracker_for(task: TaskModel, trial: Trial, expected_durations: Mapping[int, float] | None = None) -> ActionTracker:
    """The tracker a recorded trial calls for: its timeline, marked predicted when a model made it."""
    if trial.actions_predicted:
        return PredictedTimelineTracker(task, trial.action_confidence, expected_durations)
    return TimelineTracker(task, expected_durations)
