"""Shared vocabulary at the bottom of the package: the enums every layer may use.

Like ``py_trees.common``, this module imports nothing from taskmon, so any
module can name a frame level, a verdict kind or a fusion strategy without
importing the layer that produces it. The enums are ``StrEnum``-like: each
member *is* its string (``Level.OK == "ok"``), which keeps report.json,
task YAMLs and comparisons with plain strings unchanged.
"""

from __future__ import annotations

import enum


class _StrEnum(str, enum.Enum):
    """A string enum whose ``str()`` and ``format()`` are the value (``enum.StrEnum`` is 3.11+)."""

    def __str__(self) -> str:
        return str(self.value)

    def __format__(self, spec: str) -> str:
        return format(str(self.value), spec)

    @classmethod
    def values(cls) -> tuple[str, ...]:
        return tuple(m.value for m in cls)


class Level(_StrEnum):
    """How a frame looks to the monitor (a ROS 2 diagnostic level has the same four)."""

    OK = "ok"
    WARN = "warn"
    ERROR = "error"
    STALE = "stale"


class Verdict(_StrEnum):
    """Verdicts that are not a failure mode of the task.

    An action's or trial's verdict is ``nominal``, ``unknown_failure`` (it
    failed in a way none of the task's failure modes describes),
    ``unmonitored`` (too few of its frames were scored to say; never read it
    as nominal), or the name of one of the task's failure modes (a plain
    string).
    """

    NOMINAL = "nominal"
    UNKNOWN_FAILURE = "unknown_failure"
    UNMONITORED = "unmonitored"


class FusionStrategy(_StrEnum):
    """How the calibrated votes of several detectors are fused per frame (see :mod:`taskmon.monitor.fusion`)."""

    MAX = "max"
    MEAN = "mean"
    K_OF_N = "k_of_n"
    WEIGHTED = "weighted"
    BINARY_THRESHOLD = "binary_threshold"


#: Convenience aliases for the two non-failure verdicts.
NOMINAL = Verdict.NOMINAL.value
UNKNOWN_FAILURE = Verdict.UNKNOWN_FAILURE.value
UNMONITORED = Verdict.UNMONITORED.value
#: An action (or trial) with fewer of its frames scored than this fraction, and no end-of-action verdict, is
#: ``unmonitored``: the monitor cannot say it ran as expected.
MONITORED_FRACTION = 0.5

__all__ = ["MONITORED_FRACTION", "NOMINAL", "UNKNOWN_FAILURE", "UNMONITORED", "FusionStrategy", "Level", "Verdict"]
