"""Load a task YAML into a :class:`TaskModel`, with errors at ``file:line:col``.

PyYAML's composed node tree keeps the position of every key and value. We
walk it alongside the constructed data to map each field path to its
position, validate with pydantic, then translate every pydantic error (and
every cross-check problem) back to the line and column a user can jump to.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from taskmon.errors import Problem, TaskModelError, TaskmonError
from taskmon.task.checks import check_task
from taskmon.task.model import TaskModel

PathKey = tuple[Any, ...]
Position = tuple[int, int]  # 1-based line, column

#: Defaults of the YAML resource limits, far above any real task or mapping file.
MAX_ALIASES = 10_000
MAX_BYTES = 5_000_000
MAX_ALIASES_ENV = "TASKMON_YAML_MAX_ALIASES"
MAX_BYTES_ENV = "TASKMON_YAML_MAX_BYTES"


@dataclass(frozen=True)
class YamlLimits:
    """How much a YAML file may ask of the loader.

    ``max_aliases``: alias uses, each node an alias brings in counted once
    (``*a`` of a scalar is one use; of a list of three scalars, four), so a
    "billion laughs" file of nested aliases is refused while it is composed,
    before anything is expanded. ``max_bytes``: the file's size in bytes.
    """

    max_aliases: int = MAX_ALIASES
    max_bytes: int = MAX_BYTES


def _env_limit(name: str, default: int) -> int:
    text = os.environ.get(name)
    if text is None or not text.strip():
        return default
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise TaskmonError(f"environment variable {name}: expected a positive whole number, got {text!r}")
    return value


def yaml_limits(max_aliases: int | None = None, max_bytes: int | None = None) -> YamlLimits:
    """The limits to use: the arguments given, else ``TASKMON_YAML_MAX_ALIASES`` / ``TASKMON_YAML_MAX_BYTES``,
    else the defaults (10,000 alias uses, 5 MB)."""
    return YamlLimits(max_aliases if max_aliases is not None else _env_limit(MAX_ALIASES_ENV, MAX_ALIASES),
                      max_bytes if max_bytes is not None else _env_limit(MAX_BYTES_ENV, MAX_BYTES))


class _TooMuchYaml(Exception):
    def __init__(self, message: str, mark: yaml.Mark | None) -> None:
        super().__init__(message)
        self.message = message
        self.mark = mark


class _LimitedLoader(yaml.SafeLoader):
    """PyYAML's safe loader that counts what aliases would expand to while it composes the node tree.

    Each node's expanded size (itself plus everything under it, aliases
    included) is known when it is composed; an alias adds its target's size
    to the total, so the count is exact and costs O(1) per event, and the
    tree itself keeps aliases shared (never expanded).
    """

    def __init__(self, stream: str, max_aliases: int) -> None:
        super().__init__(stream)
        self._max_aliases = max_aliases
        self._alias_uses = 0
        self._sizes: dict[int, int] = {}  # id(node) -> expanded size
        self._open: list[int] = []  # running sizes of the collections being composed

    def compose_node(self, parent: yaml.Node | None, index: object) -> yaml.Node:  # type: ignore[override]
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            target = self.anchors.get(event.anchor)
            if target is not None:
                if isinstance(target, yaml.CollectionNode) and id(target) not in self._sizes:  # still open
                    raise _TooMuchYaml(f"recursive YAML alias *{event.anchor} (refers to a node that contains it)",
                                       event.start_mark)
                size = self._sizes.get(id(target), 1)
                self._alias_uses += size
                if self._open:
                    self._open[-1] += size
                if self._alias_uses > self._max_aliases:
                    raise _TooMuchYaml(f"too many YAML aliases: expanding them would take more than "
                                       f"{self._max_aliases} alias uses (set {MAX_ALIASES_ENV} to allow more)", event.start_mark)
        return super().compose_node(parent, index)

    def compose_scalar_node(self, anchor: str | None) -> yaml.Node:  # type: ignore[override]
        node = super().compose_scalar_node(anchor)
        if self._open:
            self._open[-1] += 1
        return node

    def _collection(self, compose: Callable[[str | None], yaml.Node], anchor: str | None) -> yaml.Node:
        self._open.append(1)
        try:
            node = compose(anchor)
        finally:
            size = self._open.pop()
        self._sizes[id(node)] = size
        if self._open:
            self._open[-1] += size
        return node

    def compose_sequence_node(self, anchor: str | None) -> yaml.Node:  # type: ignore[override]
        return self._collection(super().compose_sequence_node, anchor)

    def compose_mapping_node(self, anchor: str | None) -> yaml.Node:  # type: ignore[override]
        return self._collection(super().compose_mapping_node, anchor)


def _positions(node: yaml.Node, path: PathKey, out: dict[PathKey, Position], keys: dict[PathKey, Position],
               duplicates: list[tuple[PathKey, Position]], seen_nodes: set[int] | None = None) -> None:
    """Map each field path to its position; a node reached again through an alias is not walked again."""
    out[path] = (node.start_mark.line + 1, node.start_mark.column + 1)
    seen_nodes = set() if seen_nodes is None else seen_nodes
    if id(node) in seen_nodes:
        return
    seen_nodes.add(id(node))
    if isinstance(node, yaml.MappingNode):
        seen: set[Any] = set()
        for key_node, value_node in node.value:
            key = key_node.value
            child = path + (key,)
            if key in seen:
                duplicates.append((child, (key_node.start_mark.line + 1, key_node.start_mark.column + 1)))
            seen.add(key)
            keys[child] = (key_node.start_mark.line + 1, key_node.start_mark.column + 1)
            _positions(value_node, child, out, keys, duplicates, seen_nodes)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _positions(item, path + (i,), out, keys, duplicates, seen_nodes)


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
                     schema_name: str, checks: Checks | None = None,
                     limits: YamlLimits | None = None) -> tuple[ModelT, _Locator]:
    """Parse YAML text into ``model``; every problem is raised as ``error_type`` at ``file:line:col``.

    Shared by task YAMLs and ROS bag mappings so both report errors the same way. ``checks``
    returns (field path, message) for cross-field problems of a validated model. The returned
    locator maps a field path to its position, for errors found later (a topic the bag lacks).
    ``limits`` (default :func:`yaml_limits`) bound the text's size and its alias expansion.
    """
    what = "a task" if schema_name == "task" else f"a {schema_name}"
    limits = limits or yaml_limits()
    if len(text) > limits.max_bytes or len(text.encode("utf-8", "surrogatepass")) > limits.max_bytes:
        raise error_type("", [_too_big(file, len(text.encode("utf-8", "surrogatepass")), limits)])
    loader: _LimitedLoader | None = None
    try:
        loader = _LimitedLoader(text, limits.max_aliases)  # its reader refuses control characters at once
        node = loader.get_single_node()
        data = loader.construct_document(node) if node is not None else None
    except _TooMuchYaml as exc:
        mark = exc.mark
        raise error_type("", [Problem(message=exc.message, file=file, line=mark.line + 1 if mark else None,
                                      column=mark.column + 1 if mark else None)]) from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        reason = getattr(exc, "problem", None) or str(exc)
        problem = Problem(message=f"not valid YAML: {reason}", file=file,
                          line=mark.line + 1 if mark else None, column=mark.column + 1 if mark else None)
        raise error_type("", [problem]) from None
    except (ValueError, TypeError, RecursionError) as exc:  # e.g. unhashable keys in odd YAML
        raise error_type("", [Problem(message=f"not valid YAML: {exc}", file=file)]) from None
    finally:
        if loader is not None:
            loader.dispose()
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


def _too_big(file: str, size: int, limits: YamlLimits) -> Problem:
    return Problem(message=f"the file has {size} bytes or more, more than the limit of {limits.max_bytes} "
                   f"(set {MAX_BYTES_ENV} to allow more)", file=file)


def read_yaml_text(path: Path, error_type: type[TaskmonError], limits: YamlLimits, shown: str | None = None) -> str:
    """The UTF-8 text of a YAML file, reading no more than ``limits.max_bytes`` (a huge file is refused unread)."""
    shown = shown or str(path)
    try:
        with open(path, "rb") as handle:
            raw = handle.read(limits.max_bytes + 1)
    except OSError as exc:
        raise error_type("", [Problem(message=f"cannot read the file: {exc.strerror}", file=shown)]) from None
    if len(raw) > limits.max_bytes:
        raise error_type("", [_too_big(shown, len(raw), limits)])
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error_type("", [Problem(message=f"not UTF-8 text: {exc.reason}", file=shown)]) from None


def parse_task(text: str, file: str = "<string>", max_aliases: int | None = None,
               max_bytes: int | None = None) -> TaskModel:
    """Parse and validate task YAML text; raise :class:`TaskModelError` listing every problem.

    ``max_aliases`` / ``max_bytes``: see :func:`yaml_limits`.
    """
    task, locate = parse_positioned(text, file, TaskModel, TaskModelError, "task", check_task,
                                    yaml_limits(max_aliases, max_bytes))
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


def load_task(path: str | Path, max_aliases: int | None = None, max_bytes: int | None = None) -> TaskModel:
    """Load a task YAML file (or a bundled task name such as ``bookshelf_place``).

    ``max_aliases`` / ``max_bytes`` bound alias expansion and file size (:func:`yaml_limits`).
    """
    resolved = resolve_task_path(path)
    limits = yaml_limits(max_aliases, max_bytes)
    text = read_yaml_text(resolved, TaskModelError, limits, shown=str(path))
    task, locate = parse_positioned(text, str(path), TaskModel, TaskModelError, "task", check_task, limits)
    task._source_path = resolved  # type: ignore[attr-defined]
    task._source_file = str(path)
    task._locator = locate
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
