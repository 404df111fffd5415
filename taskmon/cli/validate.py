"""``taskmon validate FILE... [--trials DIR]``: check task YAMLs, listing every problem with its position.

Besides the task schema:

- each ``detectors[i].config`` and ``features.<name>`` against the installed plugin's config model
  (a misspelt setting is an error at its line and column);
- the robot: the URDF exists and pinocchio loads it, the base, end-effector and camera frames are in it,
  each ``joint.<name>`` signal names one of its joints (:mod:`taskmon.robot.checks`);
- every failure-mode signature names an expectation, a detector or a check of the task
  (:func:`taskmon.detectors.discovery.check_signatures`);
- with ``--trials DIR``, the recorded data: the declared modalities are there, the ROI objects occur in
  ``object_boxes.json``, every action id of the data is an action of the task (:mod:`taskmon.trial.checks`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from taskmon.detectors.discovery import check_configs, check_signatures
from taskmon.errors import Problem, TaskModelError
from taskmon.robot.checks import check_robot
from taskmon.task import load_task
from taskmon.trial.checks import check_trials


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("validate", help="check task YAML files against the schema, the robot and the data",
                       description="Validate task YAMLs: the schema, each detector's and feature's config against "
                       "its installed plugin, the URDF and the frames and joints the task names in it, the "
                       "failure-mode signatures, and with --trials the recorded data. Exit 0 when all are "
                       "valid, 1 with every error listed.")
    p.add_argument("files", nargs="+", metavar="FILE", help="task YAML files (or bundled task names)")
    p.add_argument("--trials", type=Path, default=None, metavar="DIR",
                   help="also check the task against these recorded trials (a dataset folder or one trial): "
                        "modalities present, ROI objects in object_boxes.json, action ids in the task")
    return p


def problems_of(file: str, trials: Path | None = None) -> tuple[object | None, list[Problem], list[str]]:
    """(task or None, every problem, notes) of one task file."""
    try:
        task = load_task(file)
    except TaskModelError as exc:
        return None, list(exc.problems or [Problem(message=str(exc), file=file)]), []
    problems = list(check_configs(task))
    robot = check_robot(task)
    problems += robot.problems
    problems += check_signatures(task)
    notes = list(robot.notes)
    if trials is not None:
        found = check_trials(task, trials)
        problems += found.problems
        notes.append(f"checked against {found.trials} trials in {trials}")
    return task, problems, notes


def run(args: argparse.Namespace) -> int:
    failed = 0
    for file in args.files:
        task, problems, notes = problems_of(file, args.trials)
        for note in notes:
            print(f"{file}: note: {note}", file=sys.stderr)
        if problems:
            failed += 1
            print(f"{file}: INVALID ({len(problems)} problem{'s' if len(problems) != 1 else ''})", file=sys.stderr)
            for problem in problems:
                print(f"  {problem}", file=sys.stderr)
            continue
        print(f"{file}: ok ({task.task}: {len(task.actions)} actions, {len(task.failure_modes)} failure modes, "
              f"{len(task.detectors)} detectors)")
    return 1 if failed else 0
