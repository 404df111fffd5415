"""A bad trial does not stop a batch: it is reported, skipped, and the run ends with a distinct exit code.

``taskmon fit``, ``monitor`` and ``eval`` over a dataset load and process
each trial on its own. A trial that fails to load (a damaged video, NaN
timestamps, a truncated file), to monitor or to write becomes a
:class:`TrialProblem` (trial, stage, reason on one line); the other trials
are processed; the verdict table and the index page list it as failed; the
command ends with a summary and exit code :data:`EXIT_TRIALS_FAILED` (3).
``--fail-fast`` keeps the old behaviour: the first bad trial stops the run
with its error (exit code 1).

Exit codes of the batch commands: 0 every trial processed; 1 an error that
stops the run (bad task, bad models, a bad trial with ``--fail-fast``, a
renderer that failed); 3 some trials failed and were skipped; 2 bad command
line; 130 interrupted.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

from taskmon.errors import TaskmonError

#: Exit code of a batch command that processed some trials and skipped others that failed.
EXIT_TRIALS_FAILED = 3

log = logging.getLogger(__name__)
T = TypeVar("T")


@dataclass(frozen=True)
class TrialProblem:
    """A trial the batch could not process: which, at what stage (load, monitor, write), and why."""

    trial: str
    stage: str
    reason: str

    def line(self) -> str:
        return f"{self.trial}: {self.stage} failed: {self.reason}"

    def to_json(self) -> dict[str, str]:
        return {"trial": self.trial, "stage": self.stage, "reason": self.reason}


def reason_of(exc: BaseException) -> str:
    """One line for an error: the message of a TaskmonError, else the type and message."""
    text = str(exc) if isinstance(exc, TaskmonError) else f"{type(exc).__name__}: {exc}"
    return " ".join(text.split()) or type(exc).__name__


def attempt(trial: str | Path, stage: str, work: Callable[[], T], problems: list[TrialProblem],
            fail_fast: bool) -> T | None:
    """``work()``; on an error, record a problem and return None (or re-raise with ``fail_fast``)."""
    try:
        return work()
    except KeyboardInterrupt:
        raise
    except Exception as exc:  # noqa: BLE001 - one bad trial must not stop the batch
        if fail_fast:
            raise
        problem = TrialProblem(str(trial), stage, reason_of(exc))
        log.warning(problem.line())
        problems.append(problem)
        return None


def load_each(paths: Sequence[str | Path], problems: list[TrialProblem], fail_fast: bool = False) -> list:
    """Load every trial that loads; the others become problems."""
    from taskmon.trial.layouts import load_trial

    loaded = []
    for path in paths:
        trial = attempt(path, "load", lambda path=path: load_trial(path), problems, fail_fast)
        if trial is not None:
            loaded.append(trial)
    return loaded


def summary_line(problems: Sequence[TrialProblem], total: int) -> str:
    return (f"{len(problems)} of {total} trials failed and were skipped (see the warnings above); "
            f"the others were processed")
