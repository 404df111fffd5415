"""Checks of a task's robot block against its URDF, for ``taskmon validate``.

The task schema cannot know whether ``robot.urdf`` exists, whether pinocchio
builds a model from it, whether the frames the task names are in it, or
whether a ``joint.<name>`` signal names one of its joints. This module loads
the URDF and says, for each problem, which field of the task YAML it is (a
:class:`~taskmon.errors.Problem` at ``file:line:col`` when the task was
loaded from a file).

An ``example-robot-data:<name>`` URDF needs that optional package; without
it the robot is not checked, and :func:`check_robot` says so in a note
instead of an error.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field

from taskmon.errors import Problem, TaskmonError
from taskmon.robot.model import RobotModel
from taskmon.task.loading import field_problem, task_path
from taskmon.task.model import TaskModel


@dataclass
class RobotCheck:
    """What :func:`check_robot` found: errors, notes (what could not be checked), and the loaded model."""

    problems: list[Problem] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    model: RobotModel | None = None


def _closest(name: str, known: list[str]) -> str:
    close = difflib.get_close_matches(name, known, n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def load_task_robot(task: TaskModel) -> RobotModel:
    """The task's URDF as a :class:`RobotModel` (a relative path is relative to the task file)."""
    source = task_path(task)
    return RobotModel.load(task.robot.urdf, source.parent if source is not None else None)


def check_robot(task: TaskModel) -> RobotCheck:
    """Load the task's URDF and check the frames and joints the task names in it."""
    out = RobotCheck()
    spec = task.robot.urdf
    try:
        model = load_task_robot(task)
    except TaskmonError as exc:
        message = str(exc)
        if spec.startswith("example-robot-data:") and "not installed" in message:
            out.notes.append(f"robot.urdf {spec!r} not checked: the optional package example-robot-data "
                             f"is not installed")
            return out
        message = message.removeprefix("robot.urdf: ")
        out.problems.append(field_problem(task, ("robot", "urdf"), message))
        return out
    except ImportError as exc:  # pinocchio missing: the robot layer cannot run at all
        out.notes.append(f"robot.urdf not checked: {exc}")
        return out
    out.model = model
    frames = sorted({f.name for f in model.model.frames})
    named = [("base_frame", task.robot.base_frame), ("end_effector_frame", task.robot.end_effector_frame)]
    if task.robot.camera is not None:
        named.append(("camera", task.robot.camera.frame))
    for key, frame in named:
        if frame is None or model.has_frame(frame):
            continue
        path = ("robot", "camera", "frame") if key == "camera" else ("robot", key)
        out.problems.append(field_problem(
            task, path, f"frame {frame!r} is not in the URDF {model.urdf_path.name}{_closest(frame, frames)}"))
    joints = [model.model.names[j] for j in range(1, model.model.njoints)]
    for i, action in enumerate(task.actions):
        for j, expectation in enumerate(action.expectations):
            signal = getattr(expectation, "signal", None)  # object expectations have no signal
            if not signal or not signal.startswith("joint."):
                continue
            joint = expectation.signal.split(".", 1)[1]
            if joint not in joints:
                shown = ", ".join(joints[:20]) + (" ..." if len(joints) > 20 else "")
                out.problems.append(field_problem(
                    task, ("actions", i, "expectations", j, "signal"),
                    f"signal {expectation.signal!r}: {joint!r} is not a joint of the URDF {model.urdf_path.name}"
                    f"{_closest(joint, joints)} (joints: {shown})"))
    return out
