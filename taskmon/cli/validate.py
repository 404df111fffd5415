"""``taskmon validate FILE...``: check task YAMLs, listing every problem with its position.

Besides the task schema, each ``detectors[i].config`` and ``features.<name>`` is checked against the
installed plugin's config model (a misspelt setting is an error at its line and column).
"""

from __future__ import annotations

import argparse
import sys

from taskmon.detectors.discovery import require_valid_configs
from taskmon.errors import TaskModelError
from taskmon.task import load_task


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("validate", help="check task YAML files against the schema",
                       description="Validate task YAMLs, and each detector's and feature's config against its "
                       "installed plugin. Exit 0 when all are valid, 1 with every error listed.")
    p.add_argument("files", nargs="+", metavar="FILE", help="task YAML files (or bundled task names)")
    return p


def run(args: argparse.Namespace) -> int:
    failed = 0
    for file in args.files:
        try:
            task = load_task(file)
            require_valid_configs(task)
        except TaskModelError as exc:
            failed += 1
            problems = exc.problems or []
            print(f"{file}: INVALID ({len(problems) or 1} problem{'s' if len(problems) != 1 else ''})",
                  file=sys.stderr)
            for problem in problems or [exc]:
                print(f"  {problem}", file=sys.stderr)
            continue
        print(f"{file}: ok ({task.task}: {len(task.actions)} actions, {len(task.failure_modes)} failure modes, "
              f"{len(task.detectors)} detectors)")
    return 1 if failed else 0
