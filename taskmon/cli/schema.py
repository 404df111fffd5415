"""``taskmon schema``: print the JSON Schema of task YAMLs (or of reports)."""

from __future__ import annotations

import argparse
import json

from taskmon.task.model import TaskModel


def task_schema() -> dict:
    schema = TaskModel.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "taskmon task model"
    return schema


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("schema", help="print the JSON Schema of task YAMLs",
                       description="Print the JSON Schema of task YAMLs (for editors) or of report.json.")
    p.add_argument("--of", choices=["task", "report"], default="task", help="which schema (default: task)")
    p.add_argument("--out", help="write to this file instead of standard output")
    return p


def run(args: argparse.Namespace) -> int:
    if args.of == "report":
        from taskmon.report.model import Report  # built with the monitor

        schema = Report.model_json_schema()
    else:
        schema = task_schema()
    text = json.dumps(schema, indent=2)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            f.write(text + "\n")
    else:
        print(text)
    return 0
