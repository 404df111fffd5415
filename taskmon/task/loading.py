"""Load a task YAML into a :class:`TaskModel`, with errors at ``file:line:col``.

PyYAML's composed node tree keeps the position of every key and value. We
walk it alongside the constructed data to map each field path to its
position, validate with pydantic, then translate every pydantic error (and
every cross-check problem) back to the line and column a user can jump to.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from taskmon.errors import Problem, TaskModelError, TaskmonError
from taskmon.task.checks import check_task
from taskmon.task.model import TaskModel

PathKey = tuple[Any, ...]
Position = tuple[int, int]  # 1-based line, column


def _positions(node: yaml.Node, path: PathKey, out: dict[PathKey, Position], keys: dict[PathKey, Position],
               duplicates: list[tuple[PathKey, Position]]) -> None:
    out[path] = (node.start_mark.line + 1, node.start_mark.column + 1)
    if isinstance(node, yaml.MappingNode):
        seen: set[Any] = set()
        for key_node, value_node in node.value:
            key = key_node.value
            child = path + (key,)
            if key in seen:
                duplicates.append((child, (key_node.start_mark.line + 1, key_node.start_mark.column + 1)))
            seen.add(key)
            keys[child] = (key_node.start_mark.line + 1, key_node.start_mark.column + 1)
            _positions(value_node, child, out, keys, duplicates)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _positions(item, path + (i,), out, keys, duplicates)


def format_path(path: Sequence[Any]) -> str:
    text = ""
    for part in path:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            text += ("." if text else "") + str(part)
    return text or "(top level)"


class _Locator:
    """Finds the best position in the file for a field path."""

    def __init__(self, values: dict[PathKey, Position], keys: dict[PathKey, Position]) -> None:
        self.values = values
        self.keys = keys

    def __call__(self, path: PathKey, prefer_key: bool = False) -> Position | None:
        path = tuple(path)
        while True:
            if prefer_key and path in self.keys:
                return self.keys[path]
            if path in self.values:
                return self.values[path]
            if not path:
                return None
            path = path[:-1]
            prefer_key = False


def _user_loc(loc: Sequence[Any], data: Any) -> tuple[Any, ...]:
    """The location of an error in the user's data, without pydantic's union member names ("BoxROI").

    A capitalised part is dropped only where it is not a key the user wrote (``A: 1`` is a real key).
    """
    out: list[Any] = []
    current = data
    for part in loc:
        if isinstance(current, dict) and part in current:
            current = current[part]
        elif isinstance(current, list) and isinstance(part, int) and 0 <= part < len(current):
            current = current[part]
        elif isinstance(part, str) and part[:1].isupper():
            continue
        else:
            current = None
        out.append(part)
    return tuple(out)


def _pydantic_problems(err: ValidationError, file: str, locate: _Locator, schema_name: str = "task",
                       data: Any = None) -> list[Problem]:
    problems = []
    for item in err.errors(include_url=False):
        loc = _user_loc(item["loc"], data)
        kind = item["type"]
        message = item["msg"]
        key = loc[-1] if loc else "?"
        if kind == "extra_forbidden":
            message = f"unknown key '{key}' (not part of the {schema_name} schema; check its spelling)"
        elif kind == "missing":
            message = f"required key '{key}' is missing"
        elif "input" in item and kind not in ("missing",):
            shown = json.dumps(item["input"], default=str)
            if len(shown) > 60:
                shown = shown[:57] + "..."
            message = f"{message} (got {shown})"
        prefer_key = kind in ("extra_forbidden",)
        at = locate(loc if kind != "missing" else loc[:-1], prefer_key=prefer_key)
        problems.append(Problem(message=message, file=file, line=at[0] if at else None,
                                column=at[1] if at else None, field=format_path(loc)))
    # One problem per (field, message): unions repeat the same complaint per member.
    unique: dict[tuple[str | None, str], Problem] = {}
    for p in problems:
        unique.setdefault((p.field, p.message), p)
    return list(unique.values())


ModelT = TypeVar("ModelT", bound=BaseModel)
Checks = Callable[[Any], list[tuple[tuple[Any, ...], str]]]


def parse_positioned(text: str, file: str, model: type[ModelT], error_type: type[TaskmonError],
                     schema_name: str, checks: Checks | None = None) -> tuple[ModelT, _Locator]:
    """Parse YAML text into ``model``; every problem is raised as ``error_type`` at ``file:line:col``.

    Shared by task YAMLs and ROS bag mappings so both report errors the same way. ``checks``
    returns (field path, message) for cross-field problems of a validated model. The returned
    locator maps a field path to its position, for errors found later (a topic the bag lacks).
    """
    what = "a task" if schema_name == "task" else f"a {schema_name}"
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.load(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        reason = getattr(exc, "problem", None) or str(exc)
        problem = Problem(message=f"not valid YAML: {reason}", file=file,
                          line=mark.line + 1 if mark else None, column=mark.column + 1 if mark else None)
        raise error_type("", [problem]) from None
    except (ValueError, TypeError, RecursionError) as exc:  # e.g. unhashable keys in odd YAML
        raise error_type("", [Problem(message=f"not valid YAML: {exc}", file=file)]) from None
    if node is None or data is None:
        raise error_type("", [Problem(message=f"the file is empty; expected {what} mapping", file=file)])
    if not isinstance(data, dict):
        raise error_type("", [Problem(message=f"expected a mapping of {schema_name} fields at the top level, "
                                      f"got {type(data).__name__}", file=file, line=1, column=1)])
    values: dict[PathKey, Position] = {}
    keys: dict[PathKey, Position] = {}
    duplicates: list[tuple[PathKey, Position]] = []
    _positions(node, (), values, keys, duplicates)
    locate = _Locator(values, keys)
    problems = [Problem(message=f"duplicate key '{path[-1]}' (YAML would silently keep the last one)",
                        file=file, line=pos[0], column=pos[1], field=format_path(path))
                for path, pos in duplicates]
    try:
        parsed = model.model_validate(data)
    except ValidationError as err:
        raise error_type("", problems + _pydantic_problems(err, file, locate, schema_name, data)) from None
    for path, message in (checks(parsed) if checks else []):
        at = locate(path)
        problems.append(Problem(message=message, file=file, line=at[0] if at else None,
                                column=at[1] if at else None, field=format_path(path)))
    if problems:
        raise error_type("", problems)
    return parsed, locate


def parse_task(text: str, file: str = "<string>") -> TaskModel:
    """Parse and validate task YAML text; raise :class:`TaskModelError` listing every problem."""
    task, locate = parse_positioned(text, file, TaskModel, TaskModelError, "task", check_task)
    task._source_file = file
    task._locator = locate
    return task


def field_problem(task: TaskModel, path: Sequence[Any], message: str, at_key: bool = False) -> Problem:
    """A problem of a loaded task's field, at the file, line and column the field was read from.

    For checks that run after loading (a detector's ``config`` against its plugin's model): the
    task layer keeps the positions, the layer that knows the plugins asks for them. ``at_key``
    points at the key (an unknown key) instead of its value.
    """
    locate = getattr(task, "_locator", None)
    at = locate(tuple(path), prefer_key=at_key) if locate is not None else None
    return Problem(message=message, file=getattr(task, "_source_file", None), line=at[0] if at else None,
                   column=at[1] if at else None, field=format_path(path))


def load_task(path: str | Path) -> TaskModel:
    """Load a task YAML file (or a bundled task name such as ``bookshelf_place``)."""
    resolved = resolve_task_path(path)
    try:
        text = resolved.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise TaskModelError("", [Problem(message=f"not UTF-8 text: {exc.reason}", file=str(path))]) from None
    except OSError as exc:
        raise TaskModelError("", [Problem(message=f"cannot read the file: {exc.strerror}", file=str(path))]) from None
    task = parse_task(text, file=str(path))
    task._source_path = resolved  # type: ignore[attr-defined]
    return task


def bundled_tasks_dir() -> Path:
    """Folder of the task YAMLs shipped with taskmon (``tasks/`` in the repository)."""
    import taskmon_tasks

    return Path(taskmon_tasks.__file__).parent


def resolve_task_path(path: str | Path) -> Path:
    """A path as given, or a bundled task by name (``bookshelf_place`` -> tasks/bookshelf_place.yaml)."""
    candidate = Path(path)
    if candidate.exists() or candidate.suffix in (".yaml", ".yml") or "/" in str(path):
        return candidate
    bundled = bundled_tasks_dir() / f"{path}.yaml"
    if bundled.exists():
        return bundled
    names = ", ".join(sorted(p.stem for p in bundled_tasks_dir().glob("*.yaml")))
    raise TaskModelError("", [Problem(message=f"no such task file, and no bundled task of that name "
                                      f"(bundled: {names})", file=str(path))])


def task_path(task: TaskModel) -> Path | None:
    """The file a task was loaded from, for resolving relative paths in it."""
    return getattr(task, "_source_path", None)
