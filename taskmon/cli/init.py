"""``taskmon init --trials DIR [--mapping M] [--urdf PATH] [--task-name NAME] --out task.yaml``: draft a task YAML.

Argument parsing and printing only; the drafting is :func:`taskmon.pipeline.authoring.draft_task`
(actions, durations, gripper and force expectations, the robot and camera blocks, object regions and
camera motion, measured from the nominal trials, each number commented with where it came from).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from taskmon.atomic import write_text
from taskmon.errors import TaskmonError
from taskmon.pipeline.authoring import UNLISTED_FAILURE, draft_task


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("init", help="draft a task YAML from recorded nominal trials",
                       description="Draft a task YAML from nominal trials: the actions in the order they ran, "
                                   "duration bounds, gripper and tared force/torque expectations the data supports, "
                                   "the robot block (URDF frames, camera from camera_info.json), object regions "
                                   "and camera motion per action, failure-mode stubs as comments. Every number is "
                                   "commented with its origin; the draft validates, fits and evaluates as written.")
    p.add_argument("--trials", required=True, type=Path, metavar="DIR",
                   help="dataset folder (its 'train' split when split.json exists; failed trials are left out), "
                        "or with --mapping a folder of ROS bags")
    p.add_argument("--mapping", type=Path, default=None, metavar="M",
                   help="bag mapping YAML (see `taskmon import-bag`): read every bag in DIR through it")
    p.add_argument("--urdf", type=Path, default=None, metavar="PATH",
                   help="the robot's URDF (default: robot.urdf at the dataset root, else the bundled robot named "
                        "in task_info.json)")
    p.add_argument("--task-name", default=None, metavar="NAME",
                   help="the task's name (default: the task named in task_info.json, else the folder's name)")
    p.add_argument("--out", required=True, type=Path, metavar="TASK_YAML", help="the task YAML to write")
    p.add_argument("--force", action="store_true", help="replace an existing TASK_YAML")
    return p


def run(args: argparse.Namespace) -> int:
    if args.out.exists() and not args.force:
        raise TaskmonError(f"{args.out}: exists; pass --force to replace it, or choose another --out")
    if args.out.exists() and args.out.is_dir():
        raise TaskmonError(f"{args.out}: is a folder; --out names the task YAML file to write")
    draft = draft_task(args.trials, args.out, mapping=args.mapping, urdf=args.urdf, task_name=args.task_name)
    write_text(args.out, draft.text)
    task = draft.task
    n_exp = sum(len(a.expectations) for a in task.actions)
    print(f"wrote {args.out}: task {task.task}, {len(task.actions)} actions, {n_exp} expectations, "
          f"{len(task.detectors)} detectors, from {draft.trials} nominal trials")
    for note in draft.notes:
        print(f"  note: {note}")
    modes = ("list your failure modes in place of the catch-all unlisted_failure"
             if [m.name for m in task.failure_modes] == [UNLISTED_FAILURE] else "review the drafted failure_modes")
    print(f"next: taskmon validate {args.out} --trials {args.trials}; {modes}; "
          f"taskmon fit --task {args.out} --trials {args.trials} --out MODELS")
    return 0
