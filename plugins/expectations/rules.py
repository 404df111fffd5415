"""Checking a task's symbolic expectations frame by frame, as a trial streams in.

The :class:`ExpectationChecker` follows the current action and evaluates,
for every frame, what the task YAML says must hold:

- duration bounds: too long is flagged from the first frame the action has
  run longer than ``duration.max`` (and stays flagged while it runs); too
  short can only be known when the action ends;
- ``when: always`` bounds at every frame after ``after_s``;
- ``when: eventually`` bounds that must hold at least once within
  ``within_s`` of the action start: flagged from the first frame past the
  deadline (or at the action end when it ends earlier without them holding);
- ``when: at_end`` bounds on the action's last reading;
- the observed order of actions against the task's action graph: an action
  entered through a transition the graph does not allow is flagged while it
  runs.

Each :class:`Violation` names the expectation, the action, the time and the
margin (negative: how far the reading is on the wrong side of its bound),
so the detector's evidence is a sentence an operator can act on. State is
one record per running action, so memory stays flat over long streams.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from taskmon_plugins.expectations.signals import SignalReader, format_value, signal_reader

from taskmon.observation import ActionState, Observation
from taskmon.task.graph import order_violations
from taskmon.task.model import Action, Expectation, TaskModel

#: Names under which the non-YAML checks appear in Score.details.violations (for failure-mode signatures).
DURATION_TOO_LONG = "duration_too_long"
DURATION_TOO_SHORT = "duration_too_short"
ACTION_ORDER = "action_order"

#: Raw scores of violations lie in [1, 1 + MAX_SEVERITY]; 0 means every expectation holds.
MAX_SEVERITY = 4.0
_EPS = 1e-9


@dataclass
class Violation:
    """One expectation that does not hold, in the operator's words."""

    name: str
    kind: str  # always | eventually | at_end | duration_max | duration_min | order
    action: str
    time: float  # absolute time of the observation
    trial_time: float  # seconds since the trial started
    margin: float  # < 0: how far on the wrong side of the bound
    value: float | None
    bound: float | None
    unit: str
    sentence: str

    @property
    def severity(self) -> float:
        """Raw score of this violation: 1 plus the margin relative to its bound (capped)."""
        reference = max(abs(self.bound), 1.0) if self.bound is not None and math.isfinite(self.bound) else 1.0
        return 1.0 + min(abs(self.margin) / reference, MAX_SEVERITY)

    def to_json(self) -> dict[str, Any]:
        return {"expectation": self.name, "kind": self.kind, "action": self.action, "time": self.time,
                "trial_time": self.trial_time, "margin": self.margin, "value": self.value,
                "bound": self.bound, "unit": self.unit, "sentence": self.sentence}


def _unlearned(e: Expectation) -> Expectation:
    """The expectation with a bound still to be learned left out (checks nothing on that side)."""
    if not e.learns:
        return e
    return e.model_copy(update={k: None for k in ("above", "below") if getattr(e, k) == "learn"})


def bound_margin(value: float, above: float | None, below: float | None) -> tuple[float, float | None]:
    """(margin, violated bound): margin >= 0 when the value lies within its bounds (inclusive)."""
    margins: list[tuple[float, float | None]] = []
    if above is not None:
        margins.append((value - above, above))
    if below is not None:
        margins.append((below - value, below))
    return min(margins, key=lambda m: m[0]) if margins else (math.inf, None)


def expected_words(above: float | None, below: float | None, unit: str) -> str:
    if above is not None and below is not None:
        return f"between {format_value(above, unit)} and {format_value(below, unit)}"
    if above is not None:
        return f"above {format_value(above, unit)}"
    return f"below {format_value(below, unit)}"  # type: ignore[arg-type]


def _signed(value: float, unit: str) -> str:
    text = format_value(value, unit)
    return text if value < 0 or not math.isfinite(value) else f"+{text}"


@dataclass
class _Rule:
    expectation: Expectation
    reader: SignalReader


@dataclass
class _Run:
    """What the checker remembers about the action that is running."""

    action: Action
    start_time: float
    last_time: float
    satisfied: dict[str, bool] = field(default_factory=dict)  # eventually rules that held once
    best: dict[str, float] = field(default_factory=dict)  # eventually: best margin so far
    best_value: dict[str, float] = field(default_factory=dict)
    last_value: dict[str, float] = field(default_factory=dict)  # at_end: latest finite reading
    reference: dict[str, float] = field(default_factory=dict)  # relative_to: action_start: the first reading
    order: Violation | None = None
    missed: dict[str, Violation] = field(default_factory=dict)  # eventually deadlines passed
    finished: bool = False


class RunEnds:
    """When a checker's runs of an action end, for the end-of-action checks (``_finish``).

    Shared by :class:`ExpectationChecker` and the object expectations: a run
    ends at the next action's first frame (queued in ``_ended`` by ``frame``)
    or, for the running one, one frame period after its last frame.
    """

    _ended: list[tuple[Any, float]]
    _run: Any
    _frame_period: float

    def action_ended(self, end_time: float | None = None) -> list[Violation]:
        """End-of-action violations of the run that just ended (or of the running one at trial end).

        Each run is finished once, however often this is called.
        """
        if self._ended:
            run, end = self._ended.pop(0)
        elif self._run is not None and not self._run.finished:
            run = self._run
            # called with the action's last frame (the next one not seen yet): the action lasts until
            # the next frame, one frame period later; called with the next action's first frame: its time
            end = end_time if end_time is not None and end_time > run.last_time + _EPS \
                else run.last_time + self._frame_period
        else:
            return []
        return self._finish(run, end)

    def trial_ended(self) -> list[Violation]:
        """End-of-action violations of the action running when the trial ended."""
        run = self._run
        if run is None or run.finished:
            return []
        return self._finish(run, run.last_time + self._frame_period)

    def _finish(self, run: Any, end: float) -> list[Violation]:
        raise NotImplementedError


class ExpectationChecker(RunEnds):
    """Streams observations through a task's expectations; see the module docstring."""

    def __init__(self, task: TaskModel, joint_names: tuple[str, ...] = (), check_order: bool = True,
                 check_durations: bool = True) -> None:
        self.task = task
        self.check_order = check_order
        self.check_durations = check_durations
        # a bound still to be learned (``above: learn``) checks nothing until set_bounds places it
        self.rules: dict[int, list[_Rule]] = {
            a.id: [_Rule(_unlearned(e), signal_reader(e.signal, joint_names)) for e in a.signal_expectations]
            for a in task.actions}
        #: While not None, every checked reading lands here: (action id, expectation) -> [(run start, elapsed,
        #: value)] (how ``taskmon fit`` measures nominal trials against the bounds).
        self.record: dict[tuple[int, str], list[tuple[float, float, float]]] | None = None
        self._tared = {r.reader.name: r.reader for rules in self.rules.values() for r in rules
                       if r.expectation.tare}
        self.reset()

    @property
    def modalities(self) -> tuple[str, ...]:
        found = {r.reader.modality for rules in self.rules.values() for r in rules}
        return tuple(sorted(found))

    def set_bounds(self, bounds: dict[tuple[int, str], dict[str, float]]) -> None:
        """Place learned bounds: (action id, expectation name) -> {"above": x} and/or {"below": y}."""
        for action_id, rules in self.rules.items():
            for rule in rules:
                placed = bounds.get((action_id, rule.expectation.name))
                if placed:
                    rule.expectation = rule.expectation.model_copy(
                        update={k: float(v) for k, v in placed.items() if k in ("above", "below")})

    def reset(self) -> None:
        self._run: _Run | None = None
        self._previous_action: str | None = None
        self._trial_start: float | None = None
        self._tare: dict[str, np.ndarray] = {}
        self._ended: list[tuple[_Run, float]] = []  # runs whose end checks wait for action_ended
        self._last_time: float | None = None
        self._frame_period = 0.0  # latest interval between frames: an action lasts until the next frame
        self.readings: list[dict[str, Any]] = []  # this frame's checked signals against their bounds (report traces)

    # -- per frame ---------------------------------------------------------------------
    def frame(self, observation: Observation, action: ActionState,
              trial_start: float | None = None) -> list[Violation]:
        """Violations that hold at this frame (the running action's checks)."""
        self.readings = []
        if self._trial_start is None:
            self._trial_start = observation.time if trial_start is None else trial_start
        self._update_tare(observation)
        if self._last_time is not None and observation.time > self._last_time:
            self._frame_period = observation.time - self._last_time
        self._last_time = observation.time
        run = self._follow(observation, action)
        if run is None:
            return []
        run.last_time = observation.time
        elapsed = observation.time - run.start_time
        found: list[Violation] = []
        if run.order is not None:
            found.append(run.order)
        if self.check_durations and run.action.duration.max is not None \
                and elapsed > run.action.duration.max + _EPS:
            limit = run.action.duration.max
            margin = limit - elapsed
            found.append(self._violation(
                DURATION_TOO_LONG, "duration_max", run.action, observation.time, margin, elapsed, limit, "s",
                f"running for {elapsed:.2f} s, expected at most {limit:.2f} s "
                f"(margin {margin:.2f} s)"))
        for rule in self.rules.get(run.action.id, []):
            found.extend(self._check(rule, run, observation, elapsed))
        return found

    def _follow(self, observation: Observation, action: ActionState) -> _Run | None:
        """The run of the current action, starting a new one (and closing the old) on a change."""
        current = self.task.action_by_id(action.id) if action.id is not None else None
        run = self._run
        same = (run is not None and current is not None and run.action.id == current.id
                and abs(run.start_time - action.start_time) < 1e-9)
        if same:
            return run
        if run is not None and not run.finished:
            self._ended.append((run, observation.time))
            del self._ended[:-4]  # bounded: the monitor collects at most the latest few
        if current is None:
            self._run = None
            return None
        new = _Run(action=current, start_time=action.start_time, last_time=observation.time)
        if self.check_order:
            new.order = self._order_violation(current, observation.time)
        self._previous_action = current.name
        self._run = new
        return new

    def _order_violation(self, action: Action, time: float) -> Violation | None:
        previous = self._previous_action
        observed = [action.name] if previous is None else [previous, action.name]
        bad = [b for b in order_violations(self.task, observed) if previous is None or b[0] == 1]
        if not bad:
            return None
        if previous is None:
            sentence = f"action '{action.name}' started the task, which the action graph does not allow"
        else:
            sentence = f"action '{action.name}' followed '{previous}', which the action graph does not allow"
        return self._violation(ACTION_ORDER, "order", action, time, -1.0, None, None, "", sentence)

    def _check(self, rule: _Rule, run: _Run, observation: Observation, elapsed: float) -> list[Violation]:
        e = rule.expectation
        value = rule.reader.value(observation, self._tare.get(rule.reader.name) if e.tare else None)
        if elapsed + _EPS < e.after_s:
            return []
        if e.relative_to is not None:
            value = self._relative(e, run, value)
        unit = self._unit(rule)
        finite = math.isfinite(value)
        if finite:
            self.readings.append({"name": e.name, "label": self._label(rule), "value": float(value),
                                  "unit": unit, "above": e.above, "below": e.below, "when": e.when})
        if finite:
            run.last_value[e.name] = value
            if self.record is not None:
                self.record.setdefault((run.action.id, e.name), []).append((run.start_time, elapsed, value))
        if e.when == "always":
            if not finite:
                return []
            margin, bound = bound_margin(value, e.above, e.below)
            if margin >= 0:
                return []
            return [self._violation(
                e.name, "always", run.action, observation.time, margin, value, bound, unit,
                f"{self._label(rule)} = {format_value(value, unit)}, expected "
                f"{expected_words(e.above, e.below, unit)} (margin {_signed(margin, unit)})")]
        if e.when == "eventually":
            assert e.within_s is not None
            if run.satisfied.get(e.name):
                return []
            if elapsed <= e.within_s + _EPS:
                if finite:
                    margin, _ = bound_margin(value, e.above, e.below)
                    if margin >= 0:
                        run.satisfied[e.name] = True
                        return []
                    if margin > run.best.get(e.name, -math.inf):
                        run.best[e.name] = margin
                        run.best_value[e.name] = value
                return []
            if e.name not in run.missed:
                run.missed[e.name] = self._missed(rule, run, observation.time)
            return [run.missed[e.name]]
        return []  # at_end: checked when the action ends

    def _missed(self, rule: _Rule, run: _Run, time: float) -> Violation:
        e = rule.expectation
        unit = self._unit(rule)
        margin = run.best.get(e.name, -math.inf)
        best_value = run.best_value.get(e.name)
        _, bound = bound_margin(best_value, e.above, e.below) if best_value is not None else (0.0, None)
        bound = bound if bound is not None else (e.above if e.above is not None else e.below)
        closest = "no reading" if best_value is None else f"closest {format_value(best_value, unit)}"
        return self._violation(
            e.name, "eventually", run.action, time, margin if math.isfinite(margin) else -1.0, best_value, bound,
            unit, f"{self._label(rule)} never came {expected_words(e.above, e.below, unit)} within "
            f"{e.within_s:.2f} s of the start of the action ({closest}"
            + (f", margin {_signed(margin, unit)})" if math.isfinite(margin) else ")"))

    # -- action end: RunEnds.action_ended / trial_ended call _finish -----------------------
    def _finish(self, run: _Run, end: float) -> list[Violation]:
        run.finished = True
        found: list[Violation] = []
        duration = end - run.start_time
        minimum = run.action.duration.min
        if self.check_durations and minimum > 0 and duration + _EPS < minimum:
            margin = duration - minimum
            found.append(self._violation(
                DURATION_TOO_SHORT, "duration_min", run.action, end, margin, duration, minimum, "s",
                f"lasted {duration:.2f} s, expected at least {minimum:.2f} s "
                f"(margin {margin:.2f} s)"))
        for rule in self.rules.get(run.action.id, []):
            e = rule.expectation
            if e.when == "eventually" and not run.satisfied.get(e.name) and e.name not in run.missed:
                found.append(self._missed(rule, run, end))
            elif e.when == "at_end" and e.name in run.last_value:
                value = run.last_value[e.name]
                margin, bound = bound_margin(value, e.above, e.below)
                if margin < 0:
                    unit = self._unit(rule)
                    found.append(self._violation(
                        e.name, "at_end", run.action, run.last_time, margin, value, bound, unit,
                        f"{self._label(rule)} = {format_value(value, unit)} at the end of the action, expected "
                        f"{expected_words(e.above, e.below, unit)} (margin {_signed(margin, unit)})"))
        return found

    # -- helpers -----------------------------------------------------------------------------
    def _update_tare(self, observation: Observation) -> None:
        for name, reader in self._tared.items():
            if name not in self._tare:
                value = reader.tare_value(observation)
                if value is not None:
                    self._tare[name] = value

    @staticmethod
    def _relative(e: Expectation, run: _Run, value: float) -> float:
        """The reading against the expectation's first finite reading in this run (``relative_to``)."""
        if not math.isfinite(value):
            return math.nan
        start = run.reference.setdefault(e.name, value)
        if e.change == "ratio":
            return value / start if abs(start) > 1e-6 else math.nan
        return value - start

    @staticmethod
    def _unit(rule: _Rule) -> str:
        e = rule.expectation
        return "" if e.relative_to is not None and e.change == "ratio" else rule.reader.unit

    @staticmethod
    def _label(rule: _Rule) -> str:
        e = rule.expectation
        name = f"{rule.reader.name} (tared)" if e.tare else rule.reader.name
        if e.relative_to is None:
            return name
        return f"{name} / its action-start value" if e.change == "ratio" else f"{name} change since the action start"

    def _violation(self, name: str, kind: str, action: Action, time: float, margin: float, value: float | None,
                   bound: float | None, unit: str, what: str) -> Violation:
        trial_time = time - (self._trial_start or 0.0)
        sentence = f"{what} at t={trial_time:.2f} s in action '{action.name}'"
        if kind in ("always", "eventually", "at_end"):
            sentence = f"expectation '{name}': {sentence}"
        return Violation(name=name, kind=kind, action=action.name, time=time, trial_time=trial_time,
                         margin=float(margin), value=None if value is None else float(value),
                         bound=None if bound is None else float(bound), unit=unit, sentence=sentence)
