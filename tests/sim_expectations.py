"""A small, independent reading of a task's symbolic expectations on a trial (for simulator tests).

Not the expectations detector (plugins/expectations): a direct per-action
check used to confirm that the simulator's nominal trials satisfy the task
YAMLs' expectations and that its failures violate the ones their failure
modes name, so the two can be cross-checked against each other.
"""

from __future__ import annotations

import numpy as np

from taskmon.task.model import TaskModel
from taskmon.trial.trial import GRIPPER, WRENCH, Trial

AXES = {"fx": 0, "fy": 1, "fz": 2, "tx": 3, "ty": 4, "tz": 5}


def signal_values(trial: Trial, signal: str) -> np.ndarray:
    if signal == "gripper":
        return trial.per_frame(GRIPPER)[:, 0]
    wrench = trial.per_frame(WRENCH)
    if signal == "force":
        return np.linalg.norm(wrench[:, :3], axis=1)
    if signal == "torque":
        return np.linalg.norm(wrench[:, 3:], axis=1)
    return wrench[:, AXES[signal.split(".")[1]]]


def violated(task: TaskModel, trial: Trial) -> set[str]:
    """Names of the expectations (and duration bounds) a trial violates."""
    out: set[str] = set()
    t = trial.frame_times
    for ident, start, end in trial.action_segments():
        action = task.action_by_id(ident)
        if action is None:
            continue
        t0 = t[start]
        length = (t[end + 1] if end + 1 < len(t) else t[end]) - t0
        if action.duration.max is not None and length > action.duration.max:
            out.add("duration_too_long")
        if end + 1 < len(t) and length < action.duration.min:
            out.add("duration_too_short")
        for exp in action.signal_expectations:
            values = signal_values(trial, exp.signal)[start:end + 1]
            times = t[start:end + 1] - t0
            if exp.relative_to is not None:  # against the first reading after after_s
                reference = values[int(np.argmax(times >= exp.after_s))]
                values = values / reference if exp.change == "ratio" else values - reference
            ok = np.ones(len(values), bool)
            if exp.above is not None:
                ok &= values > exp.above
            if exp.below is not None:
                ok &= values < exp.below
            if exp.when == "always":
                bad = not ok[times >= exp.after_s].all()
            elif exp.when == "eventually":
                bad = not ok[times <= exp.within_s].any()
            else:
                bad = not ok[-1]
            if bad:
                out.add(exp.name)
    return out
