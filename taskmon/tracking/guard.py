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

**Blackboard.** The guard writes, under ``namespace`` (default ``/taskmon``):
``verdict`` (nominal, a failure mode, or ``unmonitored``), ``failure_mode``
(None while nominal), ``action``, ``onset`` (s), ``evidence`` (one short
line), ``recovery`` (the task's hint for the failure mode), ``level`` (ok,
warn, error, stale). ``feedback_message`` stays short (at most
:data:`FEEDBACK_CHARS`): what failed, when, the first evidence and the hint;
the full explanation is ``guard.failure.explanation``. A monitoring error
writes level ``error`` and verdict ``unmonitored``, never nominal.

**Asynchronous stepping.** Give the guard a
:class:`taskmon.monitor.worker.MonitorWorker` wrapping ``monitor.step``
instead of the monitor: each tick then queues the observation and reads the
latest verdict the worker produced, so a slow detector never holds the
tick (the verdict is a frame or more behind). Synchronous stepping (a
monitor) stays the default.

A guard following a monitor in another process (``taskmon live``'s
``/taskmon/verdict``) is :class:`taskmon.ros2.follow.VerdictGuard`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import py_trees
from py_trees.common import Status

from taskmon.observation import Observation

ObservationSource = Callable[[], Observation | None]
#: Longest ``feedback_message``.
FEEDBACK_CHARS = 200
#: Blackboard keys the guard writes under its namespace.
BLACKBOARD_KEYS = ("verdict", "failure_mode", "action", "onset", "evidence", "recovery", "level")


def shorten(text: str | None, limit: int) -> str:
    text = " ".join((text or "").split())
    return text if len(text) <= limit else text[: limit - 1].rstrip() + "…"


def evidence_of(explanation: str | None) -> str:
    """The first piece of evidence in a monitor explanation (the sentence naming an expectation or a score)."""
    text = " ".join((explanation or "").split()).split(" Recovery: ")[0]
    sentences = [s.strip() for s in text.replace(". ", ".\n").split("\n") if s.strip()]
    for clue in (" = ", "expected", "expectation '", "score"):
        for sentence in sentences:
            if clue in sentence:
                return sentence
    return sentences[-1] if sentences else ""


class Blackboard:
    """The guard's blackboard keys under ``namespace`` (a py_trees client with write access)."""

    def __init__(self, owner: py_trees.behaviour.Behaviour, namespace: str) -> None:
        self.namespace = "/" + namespace.strip("/") if namespace.strip("/") else "/"
        self.client = owner.attach_blackboard_client(name=owner.name, namespace=self.namespace)
        for key in BLACKBOARD_KEYS:
            self.client.register_key(key=key, access=py_trees.common.Access.WRITE)
        self.write(verdict="nominal", failure_mode=None, action=None, onset=None, evidence="", recovery="",
                   level="ok")

    def write(self, **values: Any) -> None:
        for key, value in values.items():
            setattr(self.client, key, value)


class MonitorGuard(py_trees.behaviour.Behaviour):
    """Steps the monitor each tick; FAILURE when the current action has failed (see the module docstring).

    ``monitor``: a :class:`~taskmon.monitor.monitor.Monitor` (stepped on the
    tick) or a :class:`~taskmon.monitor.worker.MonitorWorker` (stepped on its
    own thread). ``namespace``: where the blackboard keys go (None: no
    blackboard).
    """

    def __init__(self, monitor: Any, observe: ObservationSource, name: str = "monitor guard",
                 nominal: Status = Status.RUNNING, fail_after_errors: int | None = None,
                 namespace: str | None = "/taskmon", task: Any = None) -> None:
        super().__init__(name=name)
        if nominal not in (Status.RUNNING, Status.SUCCESS):
            raise ValueError("MonitorGuard: nominal must be Status.RUNNING or Status.SUCCESS")
        if fail_after_errors is not None and fail_after_errors < 1:
            raise ValueError("MonitorGuard: fail_after_errors must be None or at least 1")
        self.monitor = monitor
        self.asynchronous = callable(getattr(monitor, "submit", None))
        self.observe = observe
        self.nominal = nominal
        self.fail_after_errors = fail_after_errors
        self.task = task if task is not None else getattr(getattr(monitor, "step", None), "__self__", monitor)
        self.task = getattr(self.task, "task", None)
        self.last_verdict: Any = None
        self.failure: Any = None  # the FrameVerdict that made the guard fail
        self.errors = 0
        self.consecutive_errors = 0
        self._worker_errors = 0
        self.blackboard = Blackboard(self, namespace) if namespace is not None else None

    def initialise(self) -> None:
        self.failure = None

    def _step(self, observation: Observation) -> Any:
        if not self.asynchronous:
            return self.monitor.step(observation)
        self.monitor.submit(observation)
        errors = getattr(self.monitor, "errors", 0)
        if errors > self._worker_errors:
            self._worker_errors = errors
            raise RuntimeError(f"the monitor worker failed on {errors} observations so far")
        return self.monitor.latest

    def recovery_hint(self, mode: str) -> str:
        finder = getattr(self.task, "failure_mode_by_name", None)
        found = finder(mode) if callable(finder) else None
        return (getattr(found, "recovery", None) or "") if found is not None else ""

    def update(self) -> Status:
        try:
            observation = self.observe()
            if observation is None:
                self.feedback_message = "no new observation"
                return self.nominal
            verdict = self._step(observation)
        except Exception as exc:  # noqa: BLE001 - the monitor must never break the robot's tree
            return self._error(f"{type(exc).__name__}: {exc}")
        self.consecutive_errors = 0
        if verdict is None:  # asynchronous: the worker has not produced a verdict yet
            self.feedback_message = "waiting for the monitor's first verdict"
            return self.nominal
        self.last_verdict = verdict
        action = verdict.action.name if verdict.action is not None and verdict.action.name else "no action"
        if verdict.failed:
            self.failure = verdict
            hint = self.recovery_hint(verdict.verdict)
            evidence = shorten(evidence_of(verdict.explanation), 120)
            at = f" at {verdict.onset:.2f} s" if verdict.onset is not None else ""
            self.feedback_message = shorten(f"{verdict.verdict} during '{action}'{at}: {evidence}"
                                            + (f" Recovery: {hint}" if hint else ""), FEEDBACK_CHARS)
            self._write(verdict=verdict.verdict, failure_mode=verdict.verdict, action=action, onset=verdict.onset,
                        evidence=evidence, recovery=hint, level=str(verdict.level))
            return Status.FAILURE
        fused = verdict.fused
        score = f", fused score {fused:.2f}" if fused == fused else ""
        self.feedback_message = f"{action}: {verdict.level}{score}"
        self._write(verdict=verdict.verdict, failure_mode=None, action=action, onset=None, evidence="",
                    recovery="", level=str(verdict.level))
        return self.nominal

    def _write(self, **values: Any) -> None:
        if self.blackboard is not None:
            self.blackboard.write(**values)

    def _error(self, message: str) -> Status:
        self.errors += 1
        self.consecutive_errors += 1
        record = getattr(self.monitor, "record_error", None)
        if callable(record):
            try:
                record(message)
            except Exception:  # noqa: BLE001
                pass
        self.feedback_message = shorten(f"monitor unavailable: {message}", FEEDBACK_CHARS)
        self._write(verdict="unmonitored", failure_mode=None, evidence=shorten(message, 120), recovery="",
                    level="error")
        if self.fail_after_errors is not None and self.consecutive_errors >= self.fail_after_errors:
            self.feedback_message = shorten(f"unmonitored: {self.consecutive_errors} monitoring errors in a row "
                                            f"(last: {message})", FEEDBACK_CHARS)
            return Status.FAILURE
        return self.nominal
