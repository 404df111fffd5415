"""The current action from a py_trees behaviour tree, through explicit action scopes.

A robot's task tree says what the robot is doing, but not in a form the
monitor can read reliably: ``tip()`` is ambiguous under Parallel composites
(two branches run at once), and snapshots of node states taken between
ticks miss an action that starts and finishes within one tick. taskmon asks
instead for *explicit* scopes: wrap the subtree that executes an action in
an :class:`ActionScope`; the scope records an event when its child starts
ticking and another when it returns SUCCESS or FAILURE or is interrupted,
each stamped with the injected clock. The :class:`BehaviourTreeTracker`
reads those events and answers the monitor's question, "which action
now?", with the same interface as the recorded-timeline tracker.

Which action is "current" when several scopes are open (nested scopes, or
siblings under a Parallel) is decided by a clear rule: the scope that
started most recently. An action that opened and closed within one tick
owns that tick's observation (a scope opened in the same tick takes over
from the next observation, with its true start time), so the monitor sees
every action and their order; when no scope is open, an action that
returned SUCCESS or FAILURE during the tick owns its observation. Only
when several actions open and close within the same single tick does the
monitor see just the latest of them; every finished run stays available in ``tracker.finished``
(bounded) with its start, end and status.

The clock is injected: the same tracker runs on simulated, replayed or
live time. The clock and the observations' ``time`` must share one time
base.
"""

from __future__ import annotations

import itertools
import time as _time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import py_trees
from py_trees.common import Status

from taskmon.errors import TaskModelError
from taskmon.observation import ActionState, Observation
from taskmon.task.model import Action, TaskModel
from taskmon.tracking.timeline import expected_duration

Clock = Callable[[], float]


@dataclass
class ActionRun:
    """One execution of an action scope: opened at ``start``, closed at ``end`` with ``status``."""

    run: int
    action: Action
    start: float
    index_in_trial: int
    end: float | None = None
    status: str | None = None  # SUCCESS | FAILURE | INTERRUPTED once closed
    reported: bool = False  # update() has returned it at least once

    @property
    def open(self) -> bool:
        return self.end is None


@dataclass(frozen=True)
class ScopeEvent:
    """A scope opened (``kind='start'``) or closed (``kind='end'``) at ``time``."""

    kind: str
    run: int
    action: str
    time: float
    status: str | None = None


class BehaviourTreeTracker:
    """Follows the action scopes of a behaviour tree; ``update(observation) -> ActionState``.

    ``clock`` stamps scope events (default ``time.monotonic`` for a live
    robot; pass the simulator's or the replay's clock otherwise).
    ``keep_finished`` bounds the history of finished runs, so memory stays
    flat over arbitrarily long runs.
    """

    def __init__(self, task: TaskModel, clock: Clock = _time.monotonic,
                 expected_durations: Mapping[int, float] | None = None, keep_finished: int = 1000) -> None:
        self.task = task
        self.clock = clock
        self.expected_durations = dict(expected_durations or {})
        self.finished: deque[ActionRun] = deque(maxlen=keep_finished)
        self.events: deque[ScopeEvent] = deque(maxlen=4 * keep_finished)
        self._ids = itertools.count()
        self.reset()

    def reset(self) -> None:
        """A new trial: forget the runs and the count (scopes still open are forgotten too)."""
        self._open: dict[int, ActionRun] = {}
        self._closed_since_update: list[ActionRun] = []
        self._last_closed: list[ActionRun] = []
        self._count = 0
        self.finished.clear()
        self.events.clear()

    # -- what the scopes call ------------------------------------------------------------
    def resolve(self, action: str | int) -> Action:
        """The task's action by name or id; TaskModelError naming the known ones otherwise."""
        found = self.task.action_by_id(action) if isinstance(action, int) else self.task.action_by_name(action)
        if found is None:
            known = ", ".join(a.name for a in self.task.actions)
            raise TaskModelError(f"action scope: task {self.task.task!r} has no action {action!r} (actions: {known})")
        return found

    def action_started(self, action: Action) -> int:
        run = ActionRun(run=next(self._ids), action=action, start=float(self.clock()), index_in_trial=self._count)
        self._count += 1
        self._open[run.run] = run
        self.events.append(ScopeEvent("start", run.run, action.name, run.start))
        return run.run

    def action_finished(self, run_id: int, status: Status) -> None:
        run = self._open.pop(run_id, None)
        if run is None:
            return  # forgotten by reset(), or closed twice
        run.end = float(self.clock())
        run.status = {Status.SUCCESS: "SUCCESS", Status.FAILURE: "FAILURE"}.get(status, "INTERRUPTED")
        self._closed_since_update.append(run)
        self.finished.append(run)
        self.events.append(ScopeEvent("end", run.run, run.action.name, run.end, run.status))

    # -- what the monitor calls -----------------------------------------------------------
    @property
    def open_runs(self) -> list[ActionRun]:
        """Scopes running now, oldest first."""
        return sorted(self._open.values(), key=lambda r: (r.start, r.run))

    def runs_since_last_update(self) -> list[ActionRun]:
        """Runs closed since the previous :meth:`update` (set by update; one-tick actions appear here)."""
        return list(self._last_closed)

    def update(self, observation: Observation) -> ActionState:
        self._last_closed, self._closed_since_update = self._closed_since_update, []
        open_runs = self.open_runs
        # Which run owns this observation (see the module docstring). The anchor is the latest-started
        # open scope or, when none is open, the latest one the monitor was following that returned
        # SUCCESS/FAILURE during the tick (it ran in it; an interrupted run did not and is not reported
        # again). A run that began since the last update, before the anchor, and already closed (a
        # one-tick action) owns this observation if the monitor has not yet seen the anchor; the anchor
        # takes over from the next one, so the monitor sees every action in order (approach -> grasp ->
        # carry, even when grasp took a single tick). A one-tick run that began after the anchor (a
        # sibling re-ticked in a Parallel) does not take over.
        closed = self._last_closed
        followed = [r for r in closed if r.reported and r.status != "INTERRUPTED"]
        anchor = open_runs[-1] if open_runs else (followed[-1] if followed else None)
        unseen = [r for r in closed if not r.reported and (anchor is None or r.run < anchor.run)]
        if anchor is not None and (anchor.reported or not unseen):
            run = anchor
        elif unseen:
            run = unseen[-1]
        else:
            return ActionState(id=None, name=None, start_time=observation.time, elapsed=0.0,
                               index_in_trial=self._count)
        run.reported = True
        end = observation.time if run.end is None else min(observation.time, run.end)
        elapsed = max(end - run.start, 0.0)
        expected = expected_duration(self.task, run.action.id, self.expected_durations)
        progress = None if not expected else min(elapsed / expected, 1.5)
        return ActionState(id=run.action.id, name=run.action.name, start_time=run.start, elapsed=elapsed,
                           progress=progress, index_in_trial=run.index_in_trial)


class ActionScope(py_trees.decorators.Decorator):
    """Binds a subtree to one of the task's actions for the monitor.

    The scope opens when the child starts ticking (``initialise``) and closes
    when the child returns SUCCESS or FAILURE, or when a parent interrupts it
    (``terminate`` with INVALID, recorded as INTERRUPTED). The scope's status
    is its child's, so wrapping changes nothing in the tree's logic.
    """

    def __init__(self, child: py_trees.behaviour.Behaviour, action: str | int, tracker: BehaviourTreeTracker,
                 name: str | None = None) -> None:
        self.action = tracker.resolve(action)
        super().__init__(name=name or f"[{self.action.name}]", child=child)
        self.tracker = tracker
        self._run: int | None = None

    def initialise(self) -> None:
        if self._run is not None:  # restarted without being closed: close the old run first
            self.tracker.action_finished(self._run, Status.INVALID)
        self._run = self.tracker.action_started(self.action)

    def update(self) -> Status:
        return self.decorated.status

    def terminate(self, new_status: Status) -> None:
        if self._run is not None:
            self.tracker.action_finished(self._run, new_status)
            self._run = None
