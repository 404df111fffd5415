"""Checks of a task against recorded trials, for ``taskmon validate --trials DIR``.

What only the data can tell: whether the modalities the task declares were
recorded, whether the objects its regions of interest name occur in
``object_boxes.json``, and whether every action id of ``robot_actions.npy``
is an action of the task. Each problem points at the field of the task YAML
that disagrees with the data (``file:line:col``) and names a trial that shows
it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from taskmon.errors import Problem, TaskmonError
from taskmon.task.loading import field_problem
from taskmon.task.model import ObjectROI, TaskModel
from taskmon.trial.layouts import find_trials, load_trial
from taskmon.trial.trial import GRIPPER, JOINT_POSITIONS, TACTILE, WRENCH, Trial


@dataclass
class TrialsCheck:
    """What :func:`check_trials` found."""

    problems: list[Problem] = field(default_factory=list)
    trials: int = 0  # trials read


def has_modality(trial: Trial, modality: str) -> bool:
    """Whether a trial recorded a modality of the task schema."""
    if modality == "video":
        return trial.frames is not None
    if modality == "human_actions":
        return trial.human_actions is not None
    stream = {"joints": JOINT_POSITIONS, "wrench": WRENCH, "gripper": GRIPPER, "tactile": TACTILE}.get(modality)
    return stream is not None and stream in trial.streams


def _example(names: list[str]) -> str:
    return f"{len(names)} trial{'s' if len(names) != 1 else ''}, e.g. {names[0]}"


def check_trials(task: TaskModel, folder: str | Path) -> TrialsCheck:
    """Read every trial of ``folder`` and check the task against them (see the module docstring).

    A trial that cannot be read is a problem of its own (its file and reason).
    """
    out = TrialsCheck()
    trials: list[Trial] = []
    for path in find_trials(folder):
        try:
            trials.append(load_trial(path))
        except TaskmonError as exc:
            out.problems.append(Problem(message=f"cannot read the trial: {exc}", file=str(path)))
    out.trials = len(trials)
    if not trials:
        return out

    for k, modality in enumerate(task.modalities):
        lacking = [t.name for t in trials if not has_modality(t, modality)]
        if lacking:
            out.problems.append(field_problem(
                task, ("modalities", k),
                f"modality {modality!r} is declared but {_example(lacking)} of {len(trials)} in {folder} did not "
                f"record it"))

    objects: set[str] = set()
    with_boxes = 0
    for trial in trials:
        if trial.object_boxes:
            with_boxes += 1
            objects |= set(trial.object_boxes)
    for i, action in enumerate(task.actions):
        for j, roi in enumerate(action.rois):
            if not isinstance(roi, ObjectROI):
                continue
            for name in set(roi.objects) | set(roi.exclude):
                if name in objects:
                    continue
                key = "objects" if name in roi.objects else "exclude"
                index = (roi.objects if key == "objects" else roi.exclude).index(name)
                if not with_boxes:
                    message = f"object {name!r}: no trial in {folder} has object_boxes.json"
                else:
                    message = (f"object {name!r} is in no object_boxes.json of {folder} (objects there: "
                               f"{', '.join(sorted(objects))})")
                out.problems.append(field_problem(task, ("actions", i, "rois", j, key, index), message))

    ids = {a.id for a in task.actions}
    unknown: dict[int, list[str]] = {}
    for trial in trials:
        if trial.actions is None:
            continue
        for value in np.unique(trial.actions):
            if int(value) not in ids:
                unknown.setdefault(int(value), []).append(trial.name)
    for value, names in sorted(unknown.items()):
        out.problems.append(field_problem(
            task, ("actions",),
            f"action id {value} occurs in robot_actions.npy of {_example(names)} in {folder}, but no action of the "
            f"task has it (ids: {sorted(ids)})"))
    return out
