"""A py_trees guard that turns a failure the monitor detects into FAILURE, so the tree can recover.

:class:`MonitorGuard` steps the :class:`~taskmon.monitor.monitor.Monitor`
with the latest observation on every tick and returns

- ``FAILURE`` when the monitor's verdict on the current action is a
  failure: ``feedback_message`` holds the monitor's explanation (what
  failed, when, why, and the task's recovery hint), ``failure`` the frame
  verdict;
- otherwise its ``nominal`` status: ``RUNNING`` by default, so that it sits
  beside the action subtree in a Parallel whose policy waits on the action
  (``SuccessOnSelected([action])``) and aborts it on failure; pass
  ``nominal=Status.SUCCESS`` to use it as a check in a Sequence.

The monitor must never break the tree: an observation source or a monitor
that raises (detectors that raise are already isolated inside the monitor)
is reported in ``feedback_message`` and counted in ``errors`` (and in the
monitor's health, when it has ``record_error``), and the guard returns its
nominal status: a monitoring problem is not a robot failure. But an
unmonitored run is never nominal: the report of a trial whose ticks all
failed says ``unmonitored``, and ``fail_after_errors=N`` makes the guard
return FAILURE after N consecutive monitoring errors, for trees that must
not go on blind.

Put the guard *after* the action subtree (last child of the Parallel), so
that on each tick the action scopes have recorded their events before the
monitor asks which action is running.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import py_trees
from py_trees.common import Status

from taskmon.observation import Observation

ObservationSource = Callable[[], Observation | None]


class MonitorGuard(py_trees.behaviour.Behaviour):
    """Steps the monitor each tick; FAILURE when the current action has failed (see the module docstring)."""

    def __init__(self, monitor: Any, observe: ObservationSource, name: str = "monitor guard",
                 nominal: Status = Status.RUNNING, fail_after_errors: int | None = None) -> None:
        super().__init__(name=name)
        if nominal not in (Status.RUNNING, Status.SUCCESS):
            raise ValueError("MonitorGuard: nominal must be Status.RUNNING or Status.SUCCESS")
        if fail_after_errors is not None and fail_after_errors < 1:
            raise ValueError("MonitorGuard: fail_after_errors must be None or at least 1")
        self.monitor = monitor
        self.observe = observe
        self.nominal = nominal
        self.fail_after_errors = fail_after_errors
        self.last_verdict: Any = None
        self.failure: Any = None  # the FrameVerdict that made the guard fail
        self.errors = 0
        self.consecutive_errors = 0

    def initialise(self) -> None:
        self.failure = None

    def update(self) -> Status:
        try:
            observation = self.observe()
            if observation is None:
                self.feedback_message = "no new observation"
                return self.nominal
            verdict = self.monitor.step(observation)
        except Exception as exc:  # noqa: BLE001 - the monitor must never break the robot's tree
            self.errors += 1
            self.consecutive_errors += 1
            message = f"{type(exc).__name__}: {exc}"
            record = getattr(self.monitor, "record_error", None)
            if callable(record):
                try:
                    record(message)
                except Exception:  # noqa: BLE001
                    pass
            self.feedback_message = f"monitor unavailable: {message}"[:200]
            if self.fail_after_errors is not None and self.consecutive_errors >= self.fail_after_errors:
                self.feedback_message = (f"unmonitored: {self.consecutive_errors} monitoring errors in a row "
                                         f"(last: {message})")[:200]
                return Status.FAILURE
            return self.nominal
        self.consecutive_errors = 0
        self.last_verdict = verdict
        action = verdict.action.name if verdict.action is not None and verdict.action.name else "no action"
        if verdict.failed:
            self.failure = verdict
            self.feedback_message = verdict.explanation or f"{verdict.verdict} during '{action}'"
            return Status.FAILURE
        fused = verdict.fused
        score = f", fused score {fused:.2f}" if fused == fused else ""
        self.feedback_message = f"{action}: {verdict.level}{score}"
        return self.nominal
