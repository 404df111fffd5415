"""Expected action durations: the one place they are computed.

An action's *progress* is its elapsed time over its expected duration, and
several parts of taskmon condition on it (the action tracker's
``ActionState.progress``, the motion expectation's progress bins, the HMM's
progress-conditioned thresholds). They must agree, so they all take the
durations from :func:`expected_durations`:

    the median, over nominal trials with a recorded timeline, of each
    execution's length from its first frame to its last plus one frame
    period (an action seen on a single frame lasted one frame, not zero).

The median rather than the mean keeps one slow execution from shifting the
progress of every other one. Trials whose timeline a model predicted are
used only when no trial has a recorded one. ``taskmon fit`` stores the
result in models.json (``expected_durations_s``); monitoring reads it back,
so progress is the same while fitting, calibrating and monitoring. Without
learned durations the tracker falls back to the middle of the YAML's
duration bounds (:func:`taskmon.tracking.timeline.expected_duration`).
"""

from __future__ import annotations

from collections.abc import Collection, Sequence

import numpy as np

from taskmon.task.model import TaskModel
from taskmon.trial.trial import Trial


def frame_period(trial: Trial) -> float:
    """Seconds between two frames of the trial (0 when it has fewer than two frames)."""
    fps = trial.fps
    return 1.0 / fps if np.isfinite(fps) and fps > 0 else 0.0


def action_lengths(trials: Sequence[Trial], action_ids: Collection[int] | None = None) -> dict[int, list[float]]:
    """Per action id, the length in seconds of each execution (first to last frame plus one frame period)."""
    recorded = [t for t in trials if t.actions is not None and not t.actions_predicted]
    usable = recorded or [t for t in trials if t.actions is not None]
    found: dict[int, list[float]] = {}
    for trial in usable:
        if trial.n_frames < 2:
            continue
        step = frame_period(trial)
        for action_id, start, end in trial.action_segments():
            if action_ids is not None and action_id not in action_ids:
                continue
            found.setdefault(action_id, []).append(float(trial.frame_times[end] - trial.frame_times[start]) + step)
    return found


def expected_durations(task: TaskModel | None, trials: Sequence[Trial],
                       action_ids: Collection[int] | None = None) -> dict[int, float]:
    """Median execution length per action id over ``trials`` (only the task's actions, or ``action_ids``)."""
    if action_ids is None and task is not None:
        action_ids = {a.id for a in task.actions}
    return {a: float(np.median(v)) for a, v in sorted(action_lengths(trials, action_ids).items()) if v}
