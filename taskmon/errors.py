"""The one family of errors taskmon raises on bad input.

Every error a user can cause (a malformed task YAML, a broken trial folder,
a bag mapping that names a missing topic) is a :class:`TaskmonError`, so the
CLI can print it as one clear message and exit with status 1 instead of
showing a traceback from deep inside a library.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Problem:
    """One thing wrong with an input, located as precisely as we can."""

    message: str
    file: str | None = None
    line: int | None = None  # 1-based
    column: int | None = None  # 1-based
    field: str | None = None  # dotted path such as "actions[2].rois[0].box"

    def __str__(self) -> str:
        where = ""
        if self.file:
            where = self.file
            if self.line is not None:
                where += f":{self.line}"
                if self.column is not None:
                    where += f":{self.column}"
            where += ": "
        what = f"{self.field}: " if self.field else ""
        return f"{where}{what}{self.message}"


class TaskmonError(Exception):
    """Base of every error caused by user input or data.

    ``problems`` lists each individual issue so that a validator can report
    them all at once instead of stopping at the first.
    """

    def __init__(self, message: str, problems: list[Problem] | None = None) -> None:
        self.problems: list[Problem] = list(problems or [])
        if self.problems and not message:
            message = "\n".join(str(p) for p in self.problems)
        super().__init__(message)


class TaskModelError(TaskmonError):
    """A task YAML does not parse or does not validate."""


class TrialError(TaskmonError):
    """A trial folder is missing files, has inconsistent shapes or bad values."""


class MappingError(TaskmonError):
    """A ROS bag topic mapping is malformed or names topics the bag lacks."""


class ReportError(TaskmonError):
    """A saved report (report.json) that cannot be read."""


class ModelFileError(TaskmonError):
    """A saved detector model is missing, foreign (not written by taskmon) or corrupt."""


class PluginError(TaskmonError):
    """A detector plugin cannot be found, loaded or configured."""


class ConfigError(TaskModelError, PluginError, ValueError):
    """A detector's or feature's ``config`` does not validate against the plugin's config model.

    Raised when a plugin is built from code (``HMMDetector(task, {"mode": "both"})``); a task YAML's
    configs are checked first and reported at ``file:line:col`` as a :class:`TaskModelError`, a saved
    detector.json's as a :class:`ModelFileError`. It is a task model error (the task's ``config:`` is
    wrong); it is also a :class:`PluginError` and a ``ValueError``, which plugins raised for bad
    configs before the configs were typed, so code that caught those still catches it.
    """


@dataclass
class ProblemList:
    """Collects problems while checking an input, then raises them together."""

    file: str | None = None
    problems: list[Problem] = field(default_factory=list)

    def add(self, message: str, **where: object) -> None:
        self.problems.append(Problem(message=message, file=self.file, **where))  # type: ignore[arg-type]

    def raise_if_any(self, error_type: type[TaskmonError], summary: str = "") -> None:
        if self.problems:
            raise error_type(summary, self.problems)
