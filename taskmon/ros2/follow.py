"""A behaviour-tree guard that follows a monitor running in another process (``taskmon live``).

:class:`VerdictGuard` subscribes to ``/taskmon/verdict`` and
``/taskmon/diagnostics`` over DDS and, like
:class:`taskmon.tracking.guard.MonitorGuard`, returns FAILURE when the
monitor reports a failure of the running execution (an ``alarm``, or an
action that ended failed), with a short ``feedback_message`` and the same
blackboard keys (verdict, failure_mode, action, onset, evidence, recovery,
level) under its namespace. Each tick only takes what has arrived: it never
waits for the network.

No diagnostics for ``stale_after_s`` (the node is gone, or the network)
writes level ``stale`` and verdict ``unmonitored``: never nominal;
``fail_when_unmonitored=True`` makes that a FAILURE too.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from typing import Any

import py_trees
from py_trees.common import Status

from taskmon.common import NOMINAL, UNMONITORED
from taskmon.ros2.live import DIAGNOSTICS_TOPIC, VERDICT_TOPIC
from taskmon.tracking.guard import FEEDBACK_CHARS, Blackboard, evidence_of, shorten

_LEVELS = {0: "ok", 1: "warn", 2: "error", 3: "stale"}


class VerdictGuard(py_trees.behaviour.Behaviour):
    """FAILURE when a live node in another process reports a failure (see the module docstring)."""

    def __init__(self, name: str = "remote monitor guard", *, domain: int | None = None,
                 nominal: Status = Status.RUNNING, namespace: str | None = "/taskmon",
                 stale_after_s: float = 1.0, fail_when_unmonitored: bool = False, participant: Any = None,
                 wall: Callable[[], float] = time.monotonic) -> None:
        super().__init__(name=name)
        from taskmon.ros2 import msgs
        from taskmon.ros2.dds import Participant

        if nominal not in (Status.RUNNING, Status.SUCCESS):
            raise ValueError("VerdictGuard: nominal must be Status.RUNNING or Status.SUCCESS")
        self.participant = participant if participant is not None else Participant(domain)
        self.verdicts = self.participant.reader(VERDICT_TOPIC, msgs.String, reliable=True, depth=200)
        self.diagnostics = self.participant.reader(DIAGNOSTICS_TOPIC, msgs.DiagnosticArray, depth=10)
        self.nominal = nominal
        self.stale_after_s = float(stale_after_s)
        self.fail_when_unmonitored = fail_when_unmonitored
        self.wall = wall
        self.blackboard = Blackboard(self, namespace) if namespace is not None else None
        self.failure: dict[str, Any] | None = None  # the verdict message that made the guard fail
        self.execution: str | None = None
        self.level = "stale"
        self._heard: float | None = None
        self._started = wall()

    def initialise(self) -> None:
        self.failure = None

    def update(self) -> Status:
        for array in self.diagnostics.take(N=50):
            for status in getattr(array, "status", ()):
                self._heard = self.wall()
                self.level = _LEVELS.get(int(status.level), "error")
                values = {kv.key: kv.value for kv in status.values}
                execution = values.get("execution")
                if execution and execution != self.execution:
                    self.execution, self.failure = execution, None
        for sample in self.verdicts.take(N=200):
            data = getattr(sample, "data", None)
            if data is None:
                continue
            try:
                message = json.loads(data)
            except ValueError:
                continue
            self._heard = self.wall()
            self._event(message)
        if self.failure is not None:
            return self._failed(self.failure)
        heard = self._heard if self._heard is not None else self._started
        if self.wall() - heard > self.stale_after_s:
            self.feedback_message = f"unmonitored: nothing from taskmon live for {self.wall() - heard:.1f} s"
            self._write(verdict=UNMONITORED, failure_mode=None, evidence="", recovery="", level="stale")
            return Status.FAILURE if self.fail_when_unmonitored else self.nominal
        self.feedback_message = f"{self.execution or 'no execution yet'}: {self.level}"
        self._write(verdict=NOMINAL, failure_mode=None, evidence="", recovery="", level=self.level)
        return self.nominal

    def _event(self, message: dict[str, Any]) -> None:
        event = message.get("event")
        execution = message.get("execution")
        if execution and execution != self.execution:
            self.execution, self.failure = execution, None
        verdict = message.get("verdict")
        if event == "alarm" or (event == "action_end" and verdict not in (None, NOMINAL, UNMONITORED)):
            if self.failure is None:
                self.failure = message
        elif event == "execution_end":
            self.execution = None

    def _failed(self, message: dict[str, Any]) -> Status:
        mode = str(message.get("verdict"))
        action = message.get("name") or "no action"
        onset = message.get("onset")
        evidence = shorten(evidence_of(message.get("explanation")), 120)
        hint = ""
        explanation = str(message.get("explanation") or "")
        if " Recovery: " in explanation:
            hint = explanation.split(" Recovery: ", 1)[1].strip()
        at = f" at {onset:.2f} s" if isinstance(onset, (int, float)) else ""
        self.feedback_message = shorten(f"{mode} during '{action}'{at}: {evidence}"
                                        + (f" Recovery: {hint}" if hint else ""), FEEDBACK_CHARS)
        self._write(verdict=mode, failure_mode=mode, action=action, onset=onset, evidence=evidence,
                    recovery=hint, level="error")
        return Status.FAILURE

    def _write(self, **values: Any) -> None:
        if self.blackboard is not None:
            self.blackboard.write(**values)
