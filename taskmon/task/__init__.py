"""Task models: the YAML a roboticist writes to tell taskmon what to expect."""

from taskmon.task.loading import load_task, parse_task, resolve_task_path
from taskmon.task.model import SCHEMA_VERSION, Action, FailureMode, TaskModel

__all__ = ["SCHEMA_VERSION", "Action", "FailureMode", "TaskModel", "load_task", "parse_task", "resolve_task_path"]
