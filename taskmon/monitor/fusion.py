"""Per-action fusion of calibrated detector votes, and the verdict on an action.

Every detector's score arrives on one scale (0 at the nominal median, 1 at
its calibrated threshold), so votes can be combined without knowing what
each detector measures. The task YAML picks the strategy:

- ``max``: the most alarmed detector decides (any alarm is an alarm);
- ``mean``: the average opinion (one loud detector is not enough);
- ``k_of_n``: the k-th largest score, so the fused score reaches 1 exactly
  when at least k detectors alarm;
- ``weighted``: weighted mean with ``DetectorSpec.weight``;
- ``binary_threshold``: the thesis' Eq. 4.8-4.9. Kinematic residuals
  (camera motion, robot body) are trusted: if one crosses its threshold the
  score is 1. Otherwise the learned score e_o / (2 max_train e_o), which on
  the common scale is half the normalised score.

Then ``fusion.min_duration_s`` asks an alarm to persist before the action is
called failed, which removes one-frame flickers.

Which failure mode? The task names, per failure mode, the actions where it
can happen and the detectors or expectations whose alarms point to it
(``signatures``). A detector that names a failure mode itself wins when
that mode is possible in this action. These are pure functions on
constructed values so they can be tested without running a monitor.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from taskmon.common import NOMINAL, UNKNOWN_FAILURE, UNMONITORED, FusionStrategy
from taskmon.detectors.score import ScoreDetails
from taskmon.monitor.identification import (
    Candidate,
    CheckEvidence,
    Held,
    rank_failure_modes,
    top_mode,
    why_not,
)
from taskmon.monitor.learned import LearnedIdentifier, evidence_features
from taskmon.task.model import FailureMode, TaskModel


@dataclass(frozen=True)
class FusionConfig:
    """How votes are fused: the task's ``fusion`` section plus per-detector weights and kinematic flags."""

    strategy: str = "max"
    k: int = 1
    min_duration_s: float = 0.0
    weights: Mapping[str, float] = field(default_factory=dict)
    kinematic: frozenset[str] = frozenset()

    def __post_init__(self) -> None:
        if self.strategy not in FusionStrategy.values():
            raise ValueError(f"unknown fusion strategy {self.strategy!r} "
                             f"(known: {', '.join(FusionStrategy.values())})")

    @classmethod
    def from_task(cls, task: TaskModel, detectors: Iterable[Any] = ()) -> FusionConfig:
        """Read the task's fusion section; a detector is kinematic by its class or by its DetectorSpec."""
        specs = {spec.instance_name: spec for spec in task.detectors}
        weights: dict[str, float] = {name: spec.weight for name, spec in specs.items()}
        kinematic = {name for name, spec in specs.items() if spec.kinematic}
        learned: list[float] = []
        for detector in detectors:
            name = getattr(detector, "instance_name", None) or getattr(detector, "name", "")
            if getattr(detector, "kinematic", False):
                kinematic.add(name)
            window = getattr(getattr(detector, "calibration", None), "min_duration_s", None)
            if isinstance(window, int | float):
                learned.append(float(window))
        # fusion.min_duration_s: learn -> the window `taskmon fit` stored in the detectors' calibrations
        min_duration = task.fusion.min_duration(max(learned) if learned else None)
        return cls(strategy=task.fusion.strategy, k=task.fusion.k, min_duration_s=min_duration,
                   weights=weights, kinematic=frozenset(kinematic))


def fuse(normalised: Mapping[str, float], config: FusionConfig) -> float:
    """Fused normalised score of one frame (>= 1 is an alarm); NaN when no detector has an opinion.

    NaN entries (no opinion, degraded, input missing) are left out; a
    ``k_of_n`` with fewer than k opinions uses all of them.
    """
    finite = {name: float(v) for name, v in normalised.items() if v is not None and math.isfinite(v)}
    if not finite:
        return float("nan")
    values = list(finite.values())
    strategy = config.strategy
    if strategy == "max":
        return max(values)
    if strategy == "mean":
        return sum(values) / len(values)
    if strategy == "k_of_n":
        k = min(max(config.k, 1), len(values))
        return sorted(values, reverse=True)[k - 1]
    if strategy == "weighted":
        weights = {name: float(config.weights.get(name, 1.0)) for name in finite}
        total = sum(weights.values())
        if total <= 0:
            return sum(values) / len(values)
        return sum(weights[name] * value for name, value in finite.items()) / total
    # binary_threshold (thesis Eq. 4.8-4.9)
    kinematic = [v for name, v in finite.items() if name in config.kinematic]
    learned = [v for name, v in finite.items() if name not in config.kinematic]
    if any(v >= 1.0 for v in kinematic):
        return 1.0
    if learned:
        return 0.5 * sum(learned) / len(learned)
    return 0.5 * max(kinematic)


@dataclass
class Persistence:
    """An alarm is confirmed once it has lasted ``min_duration_s`` (incremental, one per action).

    Frames without an opinion (NaN) neither extend nor break a run; a frame
    below the threshold breaks it.
    """

    min_duration_s: float = 0.0
    run_start: float | None = None
    run_start_index: int | None = None
    onset: float | None = None
    onset_index: int | None = None
    confirmed_at: float | None = None

    @property
    def confirmed(self) -> bool:
        return self.onset is not None

    def update(self, time: float, index: int, fused: float) -> bool:
        """Feed one frame; True on the frame where the alarm becomes confirmed."""
        if self.confirmed or not math.isfinite(fused):
            return False
        if fused < 1.0:
            self.run_start = self.run_start_index = None
            return False
        if self.run_start is None:
            self.run_start, self.run_start_index = time, index
        if time - self.run_start + 1e-9 >= self.min_duration_s:
            self.onset, self.onset_index, self.confirmed_at = self.run_start, self.run_start_index, time
            return True
        return False


def persistent_onset(times: Sequence[float], fused: Sequence[float], min_duration_s: float) -> int | None:
    """Index of the onset of the first alarm that lasts ``min_duration_s``, or None."""
    run = Persistence(min_duration_s)
    for i, (t, value) in enumerate(zip(times, fused)):
        run.update(float(t), i, float(value))
        if run.confirmed:
            return run.onset_index
    return None


@dataclass(frozen=True)
class Fired:
    """A detector that alarmed during an action, as the verdict sees it."""

    detector: str
    first_alarm: float
    peak: float
    failure_mode: str | None = None
    expectations: tuple[str, ...] = ()
    evidence: tuple[str, ...] = ()
    #: Per named check: when it first fired, on how many alarming frames, how strongly (for the ranking).
    checks: tuple[CheckEvidence, ...] = ()


@dataclass(frozen=True)
class ActionVerdict:
    """Nominal or a failure mode, with why."""

    verdict: str
    confidence: float
    onset: float | None
    contributing: tuple[str, ...]
    explanation: str
    recovery: str | None = None
    identified_by: str = ""  # "hint", "signature", "only mode", "consequence", "" (nominal or unknown)
    candidates: tuple[Candidate, ...] = ()  # every mode possible in the action, best first
    #: the evidence as the learned identifier reads it (taskmon.monitor.learned.evidence_features)
    features: Mapping[str, float] = field(default_factory=dict)
    symbolic: str = ""  # what the task model's ranking alone named (differs when a learned identifier decided)

    @property
    def failed(self) -> bool:
        return self.verdict not in (NOMINAL, UNMONITORED)


@dataclass(frozen=True)
class Lasting:
    """A confirmed failure whose effect lasts (``FailureMode.persists``): the world stays wrong after it."""

    mode: FailureMode
    action: str  # the action it happened in
    onset: float | None

    @property
    def label(self) -> str:
        """How later actions name it: 'book_dropped in approach'."""
        return f"{self.mode.name} in {self.action}"


def consequence_verdict(lasting: Lasting, action_name: str | None, onset: float | None,
                        fired: Sequence[Fired]) -> ActionVerdict:
    """The verdict on an action that ran after a lasting failure: its consequence, its own alarms folded in."""
    label = action_name or "an unknown action"
    when = f" at {_seconds(lasting.onset)}" if lasting.onset is not None else ""
    contributing = tuple(dict.fromkeys(f.detector for f in sorted(fired, key=lambda f: f.first_alarm)))
    seen = ""
    evidence = [e for item in sorted(fired, key=lambda f: f.first_alarm) for e in item.evidence[:1]]
    if evidence:
        seen = " What this action saw, folded into it: " + " ".join(
            s if s.endswith(".") else s + "." for s in dict.fromkeys(evidence[:2]))
    text = (f"Consequence of {lasting.mode.name} during '{lasting.action}'{when}: "
            f"{lasting.mode.description.rstrip('.')}; the effect lasts, so '{label}' ran in a failed state.{seen}")
    if lasting.mode.recovery:
        text += f" Recovery: {lasting.mode.recovery}"
    return ActionVerdict(lasting.mode.name, 1.0, onset, contributing, text.strip(), recovery=lasting.mode.recovery,
                         identified_by="consequence")


def modes_in_action(task: TaskModel, action_name: str | None) -> list[FailureMode]:
    """The task's failure modes that can occur in this action, in YAML order."""
    if action_name is None:
        return []
    return [mode for mode in task.failure_modes if action_name in mode.actions]


def choose_failure_mode(task: TaskModel, action_name: str | None, fired: Sequence[Fired],
                        allowed: Sequence[FailureMode] | None = None,
                        held: Mapping[str, Held] | None = None) -> tuple[FailureMode | None, str]:
    """The failure mode the alarms point to, and how it was identified (the top of :func:`rank_modes`).

    A detector's own hint naming a mode allowed in this action wins; else the
    mode with the most specific, most frequent fired signatures
    (:mod:`taskmon.monitor.identification`); else the only allowed mode;
    otherwise None (an unknown failure). ``allowed`` overrides the modes of
    the action (a trial-level verdict considers every mode of the task).
    """
    return top_mode(rank_modes(task, action_name, fired, allowed, held))


def rank_modes(task: TaskModel, action_name: str | None, fired: Sequence[Fired],
               allowed: Sequence[FailureMode] | None = None,
               held: Mapping[str, Held] | None = None) -> list[Candidate]:
    """Every failure mode possible in the action, ranked on the evidence, best first."""
    allowed = modes_in_action(task, action_name) if allowed is None else list(allowed)
    names = task.expectation_names()
    return rank_failure_modes(allowed, sorted(fired, key=lambda f: f.first_alarm), held, names)


def _seconds(value: float) -> str:
    return f"{value:.2f} s"


def failure_confidence(peak_fused: float, n_contributing: int, identified_by: str) -> float:
    """0.5 at the threshold, towards 1 as the fused score rises and detectors agree; lower when guessed."""
    peak = max(float(peak_fused), 1.0) if math.isfinite(peak_fused) else 1.0
    confidence = 1.0 - 0.5 / peak
    confidence += 0.05 * max(n_contributing - 1, 0)
    if identified_by in ("only mode", ""):
        confidence *= 0.8
    return float(min(max(confidence, 0.0), 1.0))


def nominal_confidence(peak_fused: float) -> float:
    """1 when every score stayed at the nominal median, 0.5 just under the threshold."""
    if not math.isfinite(peak_fused):
        return 0.5  # nobody had an opinion: we cannot be sure
    return float(min(max(1.0 - 0.5 * max(peak_fused, 0.0), 0.0), 1.0))


def action_verdict(task: TaskModel, action_name: str | None, start: float, end: float, *,
                   failed: bool, onset: float | None, peak_fused: float,
                   fired: Sequence[Fired], held: Mapping[str, Held] | None = None,
                   identifier: LearnedIdentifier | None = None) -> ActionVerdict:
    """The verdict on one action from its fused alarm and the detectors that fired.

    With a learned ``identifier`` (fitted on labelled failures) the mode is its
    pick among the modes possible here, where it has examples of them.
    """
    label = action_name or "an unknown action"
    if not failed:
        peak = f"{peak_fused:.2f}" if math.isfinite(peak_fused) else "no score"
        quiet = [f.detector for f in fired]
        note = (f" ({', '.join(quiet)} alarmed briefly but the fused score did not confirm a failure)"
                if quiet else "")
        return ActionVerdict(NOMINAL, nominal_confidence(peak_fused), None, (),
                             f"'{label}' ran as expected: the highest fused score was {peak} "
                             f"of the alarm threshold{note}.")
    ranked = rank_modes(task, action_name, fired, held=held)
    mode, how = top_mode(ranked)
    features = evidence_features(fired, held or {}, ranked, action_name)
    learned = ""
    symbolic = mode.name if mode is not None else UNKNOWN_FAILURE
    order = ranked  # the runner-ups as the named mode sees them
    if identifier is not None:
        pick = identifier.choose(features, ranked)
        if pick is not None:
            if pick[0] is not mode:
                learned = (f" Named by the identifier learned from labelled failures (p = {pick[1]:.2f}); "
                           f"the task model's ranking put {symbolic} first.")
            mode, how = pick[0], "learned"
            order = [c for c in ranked if c.mode is mode] + [c for c in ranked if c.mode is not mode]
    contributing = tuple(dict.fromkeys(f.detector for f in sorted(fired, key=lambda f: f.first_alarm)))
    when = "" if onset is None else f" First sign at {_seconds(onset)} ({_seconds(max(onset - start, 0.0))} " \
                                   f"into the action)."
    evidence: list[str] = []
    for item in sorted(fired, key=lambda f: f.first_alarm):
        evidence.extend(item.evidence[:2])
    words = " ".join(s if s.endswith(".") else s + "." for s in dict.fromkeys(evidence[:4]))
    who = f" Seen by {', '.join(contributing)}." if contributing else ""
    if mode is None:
        candidates = [m.name for m in modes_in_action(task, action_name)]
        possible = f" (possible here: {', '.join(candidates)})" if candidates else ""
        text = (f"Something went wrong during '{label}' that none of the task's failure modes "
                f"describes{possible}.{when}{who} {words}").strip()
        return ActionVerdict(UNKNOWN_FAILURE, failure_confidence(peak_fused, len(contributing), ""), onset,
                             contributing, text, candidates=tuple(ranked), features=features)
    description = mode.description.rstrip(".")
    text = f"{mode.name.replace('_', ' ').capitalize()} during '{label}': {description}.{when}{who}"
    if words:
        text += f" {words}"
    text += learned
    runner_ups = why_not(order)
    if runner_ups:
        text += " " + " ".join(line[0].upper() + line[1:] + "." for line in runner_ups)
    if mode.recovery:
        text += f" Recovery: {mode.recovery}"
    return ActionVerdict(mode.name, failure_confidence(peak_fused, len(contributing), how), onset, contributing,
                         text.strip(), recovery=mode.recovery, identified_by=how, candidates=tuple(ranked),
                         features=features, symbolic=symbolic)


def expectation_names(details: ScoreDetails | Mapping[str, Any]) -> tuple[str, ...]:
    """Names a score's details give for failure-mode signatures: its violations and its deviating check.

    Typed :class:`ScoreDetails` answer directly; a plain dict (from code
    written against the old untyped details) may have the shapes
    ``{"expectation": name}``, ``{"expectations": [names]}`` and
    ``{"violations": [{"expectation": name, ...}, ...]}``.
    """
    if isinstance(details, ScoreDetails):
        return details.names()
    names: list[str] = []
    single = details.get("expectation")
    if isinstance(single, str):
        names.append(single)
    many = details.get("expectations")
    if isinstance(many, (list, tuple)):
        names.extend(str(n) for n in many if isinstance(n, str))
    violations = details.get("violations")
    if isinstance(violations, (list, tuple)):
        for item in violations:
            if isinstance(item, Mapping):
                name = item.get("expectation") or item.get("name")
                if isinstance(name, str):
                    names.append(name)
            elif isinstance(item, str):
                names.append(item)
    return tuple(dict.fromkeys(names))
