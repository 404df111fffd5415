"""What the monitor remembers about one running action, updated frame by frame.

Per-action summaries are incremental (counts, sums, maxima, first alarms,
a few evidence sentences), so an action of any length costs the same
memory. When the action ends the summary becomes an :class:`ActionReport`
with its verdict from :mod:`taskmon.monitor.fusion`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from taskmon.common import MONITORED_FRACTION, NOMINAL, UNMONITORED
from taskmon.detectors.contract import DetectorScore
from taskmon.detectors.score import ScoreDetails
from taskmon.monitor.fusion import (
    ActionVerdict,
    CheckEvidence,
    Fired,
    Held,
    Lasting,
    Persistence,
    action_verdict,
    consequence_verdict,
    expectation_names,
)
from taskmon.monitor.learned import LearnedIdentifier
from taskmon.observation import ActionState
from taskmon.report.model import ActionReport, DetectorEvidence, ModeCandidate, PredictedAction
from taskmon.task.model import TaskModel

#: ActionVerdict.identified_by -> the report's word for which identifier named the mode
_IDENTIFIERS = {"hint": "detector", "signature": "symbolic", "only mode": "symbolic", "learned": "learned",
                "consequence": "consequence"}
MAX_EVIDENCE = 5  # sentences kept per detector and action
MAX_EXPECTATIONS = 20


@dataclass
class DetectorTally:
    """One detector's scores during one action."""

    name: str
    type: str
    count: int = 0
    total: float = 0.0
    peak: float = float("nan")
    threshold: float | None = None
    first_alarm: float | None = None
    first_alarm_index: int | None = None
    failure_mode: str | None = None
    evidence: list[str] = field(default_factory=list)
    expectations: list[str] = field(default_factory=list)
    degraded: bool = False
    #: name -> [first time, alarming frames, peak normalised score] of each check it named while alarming
    checks: dict[str, list[float]] = field(default_factory=dict)

    def add(self, time: float, index: int, score: DetectorScore) -> None:
        value = score.normalised
        if math.isfinite(value):
            self.count += 1
            self.total += value
            self.peak = value if not math.isfinite(self.peak) else max(self.peak, value)
        if math.isfinite(score.threshold):
            self.threshold = float(score.threshold)
        if not score.alarm:
            return
        if self.first_alarm is None:
            self.first_alarm, self.first_alarm_index = time, index
        if score.failure_mode and self.failure_mode is None:
            self.failure_mode = score.failure_mode
        names = expectation_names(score.details)
        for name in names:
            stat = self.checks.get(name)
            if stat is None:
                if len(self.checks) < MAX_EXPECTATIONS:
                    self.checks[name] = [time, 1, value if math.isfinite(value) else 1.0]
            else:
                stat[1] += 1
                if math.isfinite(value):
                    stat[2] = max(stat[2], value)
        new_names = [n for n in names if n not in self.expectations]
        # one sentence per violated expectation: the first frame says it, later frames repeat it
        sentences = _item_sentences(score.details, new_names)
        if sentences is None:
            worth_saying = bool(new_names) if names else score.evidence not in self.evidence
            sentences = [score.evidence] if score.evidence and worth_saying else []
        for sentence in sentences:
            if sentence not in self.evidence and len(self.evidence) < MAX_EVIDENCE:
                self.evidence.append(sentence)
        for name in new_names:
            if len(self.expectations) < MAX_EXPECTATIONS:
                self.expectations.append(name)

    @property
    def fired(self) -> bool:
        return self.first_alarm is not None

    def as_fired(self) -> Fired:
        return Fired(self.name, float(self.first_alarm if self.first_alarm is not None else math.inf),
                     self.peak, self.failure_mode, tuple(self.expectations), tuple(self.evidence),
                     tuple(CheckEvidence(n, float(s[0]), int(s[1]), float(s[2])) for n, s in self.checks.items()))

    def evidence_report(self) -> DetectorEvidence:
        return DetectorEvidence(
            detector=self.name, type=self.type, fired=self.fired,
            max_score=None if not math.isfinite(self.peak) else round(self.peak, 5),
            mean_score=round(self.total / self.count, 5) if self.count else None,
            first_alarm=self.first_alarm, threshold=self.threshold, failure_mode=self.failure_mode,
            evidence=list(self.evidence), degraded=self.degraded)


def _item_sentences(details: ScoreDetails, names: list[str]) -> list[str] | None:
    """Sentences of the named expectations from ``details.items`` (one per violation), if given."""
    items = details.items
    if not items:
        return None
    wanted = set(names)
    found: list[str] = []
    for item in items:
        if isinstance(item, dict) and item.get("expectation") in wanted and isinstance(item.get("sentence"), str):
            wanted.discard(item["expectation"])
            found.append(item["sentence"])
    return found


class ActionTally:
    """The running summary of one action, from its first frame to its last."""

    def __init__(self, task: TaskModel, state: ActionState, time: float, index: int,
                 detector_types: dict[str, str], min_duration_s: float,
                 held: Mapping[str, Held] | None = None, reportable: frozenset[str] = frozenset(),
                 consequence: Lasting | None = None, identifier: LearnedIdentifier | None = None) -> None:
        self.task = task
        #: a lasting failure of an earlier action: this action runs in its consequence
        self.consequence = consequence
        self.identifier = identifier
        #: expectations checked and held in earlier actions of the trial (negative evidence for the ranking)
        self.held = held if held is not None else {}
        #: check names the running detectors can report (an expectation nobody checks cannot have held)
        self.reportable = reportable
        #: checks a detector had nothing to read for in this action (ScoreDetails.unchecked): not held
        self.unchecked: set[str] = set()
        self.state = state
        # the tracker's start (a behaviour tree knows when the scope opened, maybe before this frame)
        start = state.start_time if math.isfinite(state.start_time) and state.start_time <= time else time
        self.start, self.start_frame = start, index
        self.end, self.end_frame = time, index
        self.detectors = {name: DetectorTally(name, kind) for name, kind in detector_types.items()}
        self.persistence = Persistence(min_duration_s)
        self.fused_peak = float("nan")
        self.frames = 0
        self.stale_frames = 0
        self.scored_frames = 0  # frames where at least one detector had an opinion
        self.end_scored = False  # some detector gave an end-of-action verdict
        self.confidence_total = 0.0
        self.confidence_count = 0
        self._verdict: ActionVerdict | None = None
        self.ended = False  # report() was called: the action is over
        self.end_alarm = False  # an end-of-action verdict (clip classifier) alarmed

    @property
    def name(self) -> str:
        return self.state.name or f"action_{self.state.id}"

    def add_frame(self, state: ActionState, time: float, index: int, fused: float,
                  scores: dict[str, DetectorScore], stale: bool) -> bool:
        """Feed one frame; True when this frame confirms a failure."""
        self.state = state
        self.end, self.end_frame = time, index
        self.frames += 1
        self.stale_frames += int(stale)
        if state.confidence is not None and math.isfinite(state.confidence):
            self.confidence_total += state.confidence
            self.confidence_count += 1
        if math.isfinite(fused):
            self.scored_frames += 1
            self.fused_peak = fused if not math.isfinite(self.fused_peak) else max(self.fused_peak, fused)
        for name, score in scores.items():
            tally = self.detectors.get(name)
            if tally is not None:
                tally.add(time, index, score)
        confirmed = self.persistence.update(time, index, fused)
        if confirmed:
            self._verdict = None
        return confirmed

    def add_end_scores(self, fused: float, scores: dict[str, DetectorScore]) -> None:
        """End-of-action verdicts (clip classifiers): an alarm here fails the action at its end."""
        for name, score in scores.items():
            tally = self.detectors.get(name)
            if tally is not None:
                tally.add(self.end, self.end_frame, score)
            self.unchecked.update(score.details.unchecked)
        if math.isfinite(fused):
            self.end_scored = True
            self.fused_peak = fused if not math.isfinite(self.fused_peak) else max(self.fused_peak, fused)
            if fused >= 1.0 and not self.persistence.confirmed:
                self.end_alarm = True
        self._verdict = None

    def mark_degraded(self, name: str) -> None:
        if name in self.detectors:
            self.detectors[name].degraded = True

    @property
    def failed(self) -> bool:
        return self.persistence.confirmed or self.end_alarm

    @property
    def onset(self) -> tuple[float | None, int | None]:
        if self.persistence.confirmed:
            return self.persistence.onset, self.persistence.onset_index
        if self.end_alarm:
            return self.end, self.end_frame
        return None, None

    def verdict(self) -> ActionVerdict:
        """The verdict so far (cached until new evidence arrives)."""
        if self._verdict is None or (self.failed and not self._verdict.failed):
            fired = [t.as_fired() for t in self.detectors.values() if t.fired]
            if self.consequence is not None and self.failed:
                self._verdict = consequence_verdict(self.consequence, self.state.name, self.onset[0], fired)
                return self._verdict
            self._verdict = action_verdict(self.task, self.state.name, self.start, self.end, failed=self.failed,
                                           onset=self.onset[0], peak_fused=self.fused_peak, fired=fired,
                                           held={**self._held_so_far(), **self.held}, identifier=self.identifier)
        return self._verdict

    def _held_so_far(self) -> dict[str, Held]:
        """This action's expectations that a running detector checks and that have not fired.

        While it runs, its ``always`` expectations that held so far; once it
        has ended (:meth:`report`), every one that held, as a finished check.
        """
        action = self.task.action_by_id(self.state.id) if self.state.id is not None else None
        if action is None or not self.scored_frames:
            return {}
        violated = self.violated()
        return {e.name: Held(action=self.name, end=self.end, finished=self.ended) for e in action.expectations
                if (self.ended or e.when == "always") and e.name in self.reportable and e.name not in violated
                and e.name not in self.unchecked}

    def violated(self) -> set[str]:
        """Every check name a detector reported while alarming in this action."""
        return {name for tally in self.detectors.values() for name in tally.checks}

    @property
    def monitored(self) -> bool:
        """Enough of the action was scored to call it nominal (or an end-of-action verdict was given)."""
        return self.end_scored or (self.frames > 0 and self.scored_frames >= MONITORED_FRACTION * self.frames)

    @property
    def current_verdict(self) -> str:
        return self.verdict().verdict if self.failed else NOMINAL

    def report(self) -> ActionReport:
        self.ended = True  # its end-of-action checks are in: what held is negative evidence
        self._verdict = None  # final: use all the evidence
        verdict = self.verdict()
        if not verdict.failed and not self.monitored:
            verdict = ActionVerdict(
                UNMONITORED, 0.0, None, (),
                f"'{self.name}' was not monitored: {self.scored_frames} of its {self.frames} frames were scored "
                f"({self.stale_frames} stale); taskmon cannot say it ran as expected. See the report's health.")
        onset, onset_frame = self.onset
        key_frames = sorted({self.start_frame, self.end_frame} | ({onset_frame} if onset_frame is not None else set()))
        level = "stale" if verdict.verdict == UNMONITORED else "error" if verdict.failed else (
            "stale" if self.frames and self.stale_frames == self.frames else
            "warn" if any(t.fired for t in self.detectors.values()) else "ok")
        predicted = None
        if self.state.predicted:
            mean = self.confidence_total / self.confidence_count if self.confidence_count else 0.0
            predicted = PredictedAction(confidence=round(min(max(mean, 0.0), 1.0), 4))
        return ActionReport(
            id=self.state.id, name=self.name, start=self.start, end=self.end,
            start_frame=self.start_frame, end_frame=self.end_frame, verdict=verdict.verdict, level=level,
            onset=onset, onset_frame=onset_frame, confidence=round(verdict.confidence, 4),
            explanation=verdict.explanation, recovery=verdict.recovery, contributing=list(verdict.contributing),
            detectors=[t.evidence_report() for t in self.detectors.values()], predicted=predicted,
            key_frames=key_frames,
            candidates=[ModeCandidate(name=c.mode.name, score=c.score, reason=c.reason) for c in verdict.candidates]
            if verdict.failed else [], **self._identification(verdict))

    def _identification(self, verdict: ActionVerdict) -> dict[str, str]:
        """Which identifier named a failed action's mode, and the lasting failure it is a consequence of."""
        found: dict[str, str] = {}
        if verdict.failed and verdict.identified_by in _IDENTIFIERS:
            found["identified_by"] = _IDENTIFIERS[verdict.identified_by]
        if verdict.failed and self.consequence is not None:
            found["consequence_of"] = self.consequence.label
        if verdict.failed and verdict.identified_by == "learned" and verdict.symbolic:
            found["symbolic_verdict"] = verdict.symbolic
        return found
