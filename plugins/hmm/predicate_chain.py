"""A Markov chain over symbolic predicates per action (Hegemann et al.).

The task YAML's expectations are readable statements about the robot's
signals ("the gripper is closed", "the wrist feels the object's weight").
Evaluated at every frame they become predicates: booleans grounded in the
sensor data. Their joint truth value is a symbolic state; nominal runs of an
action move through a few such states in a few ways. This detector learns,
per action, the chain of state changes seen in nominal runs and flags a
change (or a starting state) that nominal runs never made, or made rarely,
naming the predicates that changed, which is an explanation an operator can
act on ("object_in_hand became false while carrying").

Predicates come from every expectation of the task (deduplicated by signal
and bounds), or from ``config["predicates"]`` (same fields as an
expectation: name, signal, above, below, tare). A predicate changes value
only after the new value held for ``debounce_s``, so sensor noise around a
bound is not a transition.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field
from taskmon_plugins.expectations.signals import SignalReader, signal_reader

from taskmon.detectors.config import DetectorConfig
from taskmon.detectors.contract import (
    DEFAULT_TARGET_FPR,
    Calibration,
    Detector,
    FrameContext,
    ProgressCallback,
    Score,
    Threshold,
)
from taskmon.detectors.frames import replay_trial
from taskmon.errors import ModelFileError, TaskmonError
from taskmon.features.config import PluginConfig
from taskmon.observation import ActionState, Observation
from taskmon.trial.trial import Trial


@dataclass(frozen=True)
class Predicate:
    """A named boolean over one signal: above < value < below (either bound optional)."""

    name: str
    signal: str
    above: float | None = None
    below: float | None = None
    tare: bool = False

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "signal": self.signal, "above": self.above, "below": self.below,
                "tare": self.tare}

    def holds(self, value: float) -> bool | None:
        if not math.isfinite(value):
            return None
        if self.above is not None and not value > self.above:
            return False
        return not (self.below is not None and not value < self.below)


def task_predicates(task: Any, configured: Sequence[Mapping[str, Any]] | None) -> list[Predicate]:
    """The configured predicates, or every expectation of the task once per (signal, bounds, tare)."""
    if configured:
        out = []
        for i, p in enumerate(configured):
            try:
                out.append(Predicate(str(p["name"]), str(p["signal"]), p.get("above"), p.get("below"),
                                     bool(p.get("tare", False))))
            except KeyError as exc:
                raise TaskmonError(f"predicate_chain config predicates[{i}]: missing {exc}") from None
        return out
    seen: dict[tuple[Any, ...], Predicate] = {}
    for action in task.actions:
        for e in action.signal_expectations:
            if e.learns:  # a bound `taskmon fit` places is no fixed predicate
                continue
            key = (e.signal, e.above, e.below, e.tare)
            if key not in seen:
                seen[key] = Predicate(e.name, e.signal, e.above, e.below, e.tare)
    return list(seen.values())


class PredicateGrounding:
    """Evaluates the predicates on observations, with per-trial tare and debouncing."""

    def __init__(self, predicates: Sequence[Predicate], joint_names: tuple[str, ...], debounce_s: float,
                 tare_s: float) -> None:
        self.predicates = list(predicates)
        self.readers: list[SignalReader] = [signal_reader(p.signal, joint_names) for p in self.predicates]
        self.debounce_s = debounce_s
        self.tare_s = tare_s
        self.reset()

    def reset(self) -> None:
        n = len(self.predicates)
        self._state: list[bool | None] = [None] * n
        self._candidate: list[tuple[bool, float] | None] = [None] * n
        self._tare_sum: list[np.ndarray | None] = [None] * n
        self._tare_n = [0] * n
        self._first: float | None = None

    def _tare(self, i: int, obs: Observation) -> np.ndarray | None:
        if not self.predicates[i].tare:
            return None
        assert self._first is not None
        if obs.time - self._first <= self.tare_s:
            raw = self.readers[i].tare_value(obs)
            if raw is not None:
                self._tare_sum[i] = raw if self._tare_sum[i] is None else self._tare_sum[i] + raw
                self._tare_n[i] += 1
        s = self._tare_sum[i]
        return None if s is None else s / self._tare_n[i]

    def update(self, obs: Observation) -> tuple[bool | None, ...]:
        if self._first is None:
            self._first = obs.time
        for i, (p, reader) in enumerate(zip(self.predicates, self.readers)):
            now = p.holds(reader.value(obs, self._tare(i, obs)))
            if now is None:
                continue
            if self._state[i] is None:
                self._state[i] = now
                continue
            if now == self._state[i]:
                self._candidate[i] = None
                continue
            cand = self._candidate[i]
            if cand is None or cand[0] != now:
                self._candidate[i] = (now, obs.time)
                cand = self._candidate[i]
            if obs.time - cand[1] >= self.debounce_s:
                self._state[i] = now
                self._candidate[i] = None
        return tuple(self._state)


#: Outcome of a state visit that lasted until the action ended.
END = "end"


def encode(state: Sequence[bool | None]) -> str:
    """A symbolic state as a string key: 1 true, 0 false, ? unknown (per predicate, in order)."""
    return "".join("?" if v is None else ("1" if v else "0") for v in state)


class PredicateSetting(PluginConfig):
    """One predicate of ``predicates``: a signal within bounds."""

    name: str = Field(description="Name of the predicate in evidence.")
    signal: str = Field(description="Signal it reads (wrench.fz, gripper, joint.<name>, tactile...).")
    above: float | None = Field(default=None, description="True while the signal is above this.")
    below: float | None = Field(default=None, description="True while the signal is below this.")
    tare: bool = Field(default=False, description="Subtract the signal's value at the start of the trial.")


class PredicateChainConfig(DetectorConfig):
    """Settings of the ``predicate_chain`` detector."""

    predicates: list[PredicateSetting] | None = Field(default=None, description=(
        "Predicates as {name, signal, above, below, tare}; null: the task's expectations."))
    debounce_s: float = Field(default=0.15, ge=0, description="A predicate must hold this long to change state, s.")
    tare_s: float = Field(default=0.5, ge=0, description="Seconds averaged to tare tared signals.")
    smoothing: float = Field(default=0.5, ge=0, description="Additive (Laplace) smoothing of transition counts.")
    min_probability: float = Field(default=0.1, gt=0, le=1, description=(
        "A transition less likely than this is an anomaly."))
    hold_s: float = Field(default=0.5, ge=0, description="How long a surprising transition keeps its score, s.")
    scope: Literal["action", "task"] = Field(default="action", description=(
        "action: each action's chain uses its own expectations; task: all predicates."))
    score_starts: bool = Field(default=False, description="Also score the state an action starts in (timing-sensitive).")


class PredicateChainDetector(Detector):
    """Flags predicate-state transitions that nominal executions of the action did not make."""

    name: ClassVar[str] = "predicate_chain"
    version: ClassVar[str] = "1"
    modalities: ClassVar[tuple[str, ...]] = ("wrench", "gripper", "joints", "tactile")
    per_action_thresholds: ClassVar[bool] = False

    config_model: ClassVar[type[DetectorConfig]] = PredicateChainConfig
    config: PredicateChainConfig

    def __init__(self, task: Any, config: Mapping[str, Any] | None = None,
                 instance_name: str | None = None) -> None:
        super().__init__(task, config, instance_name)
        self.predicates = task_predicates(task, self.config.get("predicates"))
        if not self.predicates:
            raise ValueError("no predicates: the task has no expectations and config 'predicates' is empty")
        self.action_predicates = self._action_predicates()
        self._declare_inputs()
        # counts[action][from][to]; start[action][state]
        self.transitions: dict[int, dict[str, dict[str, int]]] = {}
        self.starts: dict[int, dict[str, int]] = {}
        self.joint_names: tuple[str, ...] = ()
        self._grounding: PredicateGrounding | None = None
        self._reset_trial_state()

    def _reset_trial_state(self) -> None:
        self._action_key: tuple[int | None, float] | None = None
        self._previous: str | None = None
        self._last_event: tuple[float, Score] | None = None

    def _declare_inputs(self) -> None:
        """Only the modalities the predicates read (the monitor skips a detector whose needed inputs are missing)."""
        used = {signal_reader(p.signal).modality for p in self.predicates}
        self._needed = tuple(m for m in self.modalities if m in used)

    def needed_modalities(self) -> tuple[str, ...]:
        return self._needed

    def _action_predicates(self) -> dict[int, list[int]]:
        """Per action, the indices of the predicates its chain watches (and, in ``_names``, what it calls them)."""
        every = list(range(len(self.predicates)))
        self._names: dict[int, list[str]] = {}
        if self.config["scope"] == "task" or self.config.get("predicates"):
            self._names = {a.id: [p.name for p in self.predicates] for a in self.task.actions}
            return {a.id: every for a in self.task.actions}
        index = {(p.signal, p.above, p.below, p.tare): i for i, p in enumerate(self.predicates)}
        out: dict[int, list[int]] = {}
        for action in self.task.actions:
            own: dict[int, str] = {}
            for e in action.signal_expectations:  # the action's own name for a shared predicate
                if e.learns:
                    continue
                own.setdefault(index[(e.signal, e.above, e.below, e.tare)], e.name)
            if own:
                out[action.id] = sorted(own)
                self._names[action.id] = [own[i] for i in sorted(own)]
        return out

    def _check_saved_states(self) -> None:
        """Each saved symbolic state has one character (0, 1 or ?) per predicate its action's chain watches."""
        for part, table in (("transitions", self.transitions), ("starts", self.starts)):
            for action_id, rows in table.items():
                width = len(self.action_predicates.get(action_id, []))
                states = [*rows] + [t for row in rows.values() if isinstance(row, dict) for t in row]
                for key in states:
                    if key != END and (len(key) != width or set(key) - set("01?")):
                        raise ModelFileError(f"detector.json: state.{part}.{action_id}: state {key!r} does not fit "
                                             f"the {width} predicates that action {action_id}'s chain watches; refit")

    def _project(self, action_id: int, full: str) -> str | None:
        """The symbolic state of one action's chain (None for an action without predicates)."""
        idx = self.action_predicates.get(action_id)
        return None if idx is None else "".join(full[i] for i in idx)

    # -- learning ---------------------------------------------------------------------------------
    def _states(self, trial: Trial) -> list[tuple[int | None, float, str]]:
        grounding = PredicateGrounding(self.predicates, trial.joint_names, float(self.config["debounce_s"]),
                                       float(self.config["tare_s"]))
        return [(c.observation.action_id, c.time, encode(grounding.update(c.observation)))
                for c in replay_trial(self.task, trial, expected_durations=self.expected_durations, with_frames=False)]

    def fit(self, trials: Sequence[Trial], progress: ProgressCallback | None = None) -> None:
        self.transitions, self.starts = {}, {}
        for n, trial in enumerate(trials):
            if trial.actions is None:
                raise TaskmonError(f"{self.instance_name}: trial {trial.name} has no action timeline")
            self.joint_names = self.joint_names or trial.joint_names
            current: int | None = None
            previous: str | None = None
            for action_id, _, full in self._states(trial):
                state = None if action_id is None else self._project(action_id, full)
                if action_id != current or state is None:
                    self._count_end(current, previous)
                    current, previous = action_id, None
                if action_id is None or state is None:
                    continue
                if previous is None:
                    start = self.starts.setdefault(action_id, {})
                    start[state] = start.get(state, 0) + 1
                elif state != previous:
                    row = self.transitions.setdefault(action_id, {}).setdefault(previous, {})
                    row[state] = row.get(state, 0) + 1
                previous = state
            self._count_end(current, previous)
            if progress:
                progress(n + 1, len(trials))
        self.fitted = True

    def _count_end(self, action_id: int | None, state: str | None) -> None:
        """The action ended in this state: an outcome of the visit like a change, so leaving a state
        that nominal runs always stay in until the end is as unseen as any other transition."""
        if action_id is None or state is None:
            return
        row = self.transitions.setdefault(action_id, {}).setdefault(state, {})
        row[END] = row.get(END, 0) + 1

    # -- probabilities ------------------------------------------------------------------------------
    def _probability(self, counts: Mapping[str, int], target: str) -> tuple[float, int]:
        """Smoothed probability of ``target`` given outgoing counts (one unseen outcome gets the smoothing)."""
        alpha = float(self.config["smoothing"])
        total = sum(counts.values())
        outcomes = len(counts) + (0 if target in counts else 1)
        return (counts.get(target, 0) + alpha) / (total + alpha * max(outcomes, 1)), counts.get(target, 0)

    def _describe(self, action_id: int, before: str | None, after: str) -> str:
        changes = []
        chosen = self._names[action_id]
        for i, name in enumerate(chosen):
            b = None if before is None else before[i]
            if b != after[i] and after[i] != "?":
                changes.append(f"{name} became {'true' if after[i] == '1' else 'false'}")
        if not changes:
            changes = [f"{name}={'true' if after[i] == '1' else 'false'}" for i, name in enumerate(chosen)
                       if after[i] != "?"]
        return ", ".join(changes)

    # -- scoring ---------------------------------------------------------------------------------------
    def reset(self) -> None:
        self._grounding = None
        self._reset_trial_state()

    def score_frame(self, context: FrameContext) -> Score | None:
        if not self.fitted:
            return None
        if self._grounding is None:
            names = context.observation.joint_names or self.joint_names
            self._grounding = PredicateGrounding(self.predicates, tuple(names), float(self.config["debounce_s"]),
                                                 float(self.config["tare_s"]))
        full = encode(self._grounding.update(context.observation))
        action = context.action
        state = None if action.id is None else self._project(action.id, full)
        if action.id is None or state is None:
            self._previous, self._action_key = None, None
            return None
        key = (action.id, action.start_time)
        event: Score | None = None
        if key != self._action_key:
            self._action_key = key
            counts = self.starts.get(action.id, {})
            if counts and self.config["score_starts"]:
                p, seen = self._probability(counts, state)
                event = self._event(p, seen, sum(counts.values()), action, None, state, start=True)
        elif state != self._previous and self._previous is not None:
            counts = self.transitions.get(action.id, {}).get(self._previous, {})
            p, seen = self._probability(counts, state)
            event = self._event(p, seen, sum(counts.values()), action, self._previous, state, start=False)
        self._previous = state
        if event is not None:
            self._last_event = (context.time, event)
        if self._last_event is not None and context.time - self._last_event[0] <= float(self.config["hold_s"]):
            return self._last_event[1]
        return Score(value=0.0)

    def _event(self, p: float, seen: int, total: int, action: ActionState, before: str | None, after: str,
               start: bool) -> Score:
        assert action.id is not None
        what = self._describe(action.id, before, after)
        how = ("never seen" if seen == 0 else f"seen {seen} times") + f" in {total} nominal "
        how += "starts" if start else "visits of the previous state"
        where = f"at the start of {action.name}" if start else f"during {action.name}"
        names = self._names[action.id]
        return Score(value=-math.log(max(p, 1e-12)),
                     evidence=f"{where}: {what} ({how}, p = {p:.3f})",
                     details={"predicates": names, "from": before, "to": after,
                              "probability": round(p, 5), "start": start})

    # -- calibration -------------------------------------------------------------------------------------
    def calibrate(self, nominal_trials: Sequence[Trial], target_fpr: float = DEFAULT_TARGET_FPR) -> Calibration:
        """Threshold at -log(min_probability): a rule on the chain's probabilities, not a frame quantile.

        Nominal transitions are (by construction) seen ones, so their frame
        scores say little about the threshold; Hegemann et al. use a
        likelihood bound, which is kept as is. The scale maps probability 1
        (score 0) to normalised 0.
        """
        threshold = -math.log(float(self.config["min_probability"]))
        self.calibration = Calibration(Threshold(threshold, threshold), target_fpr=target_fpr)
        return self.calibration

    # -- persistence ----------------------------------------------------------------------------------------
    def extra_state(self) -> dict[str, Any]:
        return {"predicates": [p.to_json() for p in self.predicates], "joint_names": list(self.joint_names),
                "transitions": {str(a): rows for a, rows in self.transitions.items()},
                "starts": {str(a): s for a, s in self.starts.items()}}

    def load_extra_state(self, state: Mapping[str, Any]) -> None:
        if not state:
            self.fitted = False
            return
        self.predicates = [Predicate(**p) for p in state["predicates"]]
        self.joint_names = tuple(state.get("joint_names") or ())
        self.transitions = {int(a): {f: dict(t) for f, t in rows.items()} for a, rows in state["transitions"].items()}
        self.starts = {int(a): dict(s) for a, s in state["starts"].items()}
        self.action_predicates = self._action_predicates()
        self._check_saved_states()
        self._declare_inputs()


