"""The failure report of one trial: what failed, in which action, when, and the evidence.

A versioned pydantic model so the JSON (``report.json``) has a schema that
other tools can check against (``taskmon schema --of report``). It is
written for an operator first: each action carries a verdict in the task's
vocabulary (``nominal`` or a failure mode's name), the onset time, a
confidence, the words of the violated expectations and the task's recovery
hint; score timelines and key frames back it up.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from taskmon.common import Level
from taskmon.errors import ReportError

REPORT_SCHEMA_VERSION = 1


class ReportModel(BaseModel):
    model_config = ConfigDict(extra="forbid")


class DetectorEvidence(ReportModel):
    """What one detector saw during one action."""

    detector: str
    type: str
    fired: bool = Field(description="The detector's calibrated score crossed its threshold in this action.")
    max_score: float | None = Field(description="Maximum normalised score (1 = threshold).")
    mean_score: float | None = None
    first_alarm: float | None = Field(default=None, description="Time (s) of the first alarm in this action.")
    threshold: float | None = Field(default=None, description="Raw-score threshold used in this action.")
    failure_mode: str | None = Field(default=None, description="Failure mode this detector pointed to, if any.")
    evidence: list[str] = Field(default_factory=list, description="Sentences for the operator.")
    degraded: bool = False


class PredictedAction(ReportModel):
    """Present when the action boundaries came from a predictor, not the robot."""

    confidence: float
    model: str | None = None


class ModeCandidate(ReportModel):
    """A failure mode the identification weighed for a failed action, best first."""

    name: str
    score: float = Field(description="Specificity-weighted evidence for it (a detector's own hint adds 10).")
    reason: str = Field(description="Why it was named, or why not (its signatures that fired, or a check that held).")


class ActionReport(ReportModel):
    """The verdict on one executed action (one run of the action in the trial)."""

    id: int | None
    name: str
    start: float
    end: float
    start_frame: int
    end_frame: int
    verdict: str = Field(description="'nominal' or the name of one of the task's failure modes.")
    level: Level = Level.OK
    onset: float | None = Field(default=None, description="Time (s) the failure was first detected.")
    onset_frame: int | None = None
    confidence: float = Field(ge=0, le=1)
    explanation: str = ""
    recovery: str | None = None
    contributing: list[str] = Field(default_factory=list, description="Detectors whose alarms made the verdict.")
    detectors: list[DetectorEvidence] = Field(default_factory=list)
    predicted: PredictedAction | None = None
    key_frames: list[int] = Field(default_factory=list)
    candidates: list[ModeCandidate] = Field(default_factory=list, description="For a failed action: every failure "
                                            "mode possible in it, ranked on the evidence, the named one first.")
    identified_by: str | None = Field(default=None, description="Which identifier named the failure mode: "
                                      "'symbolic' (ranking over the task model), 'learned' (fitted on labelled "
                                      "failures) or 'detector' (a detector's own verdict).")
    symbolic_verdict: str | None = Field(default=None, description="When the learned identifier named the mode: "
                                         "what the task model's ranking alone named (for comparison).")
    consequence_of: str | None = Field(default=None, description="For an action after a lasting failure: the "
                                       "failure it is a consequence of, as 'mode in action' (e.g. 'book_dropped "
                                       "in approach'); its own alarms are folded into that failure.")


class ScoreTimeline(ReportModel):
    """Per-frame normalised scores (1 = threshold), for plots."""

    times: list[float]
    fused: list[float | None]
    detectors: dict[str, list[float | None]] = Field(default_factory=dict)
    levels: list[Level] = Field(default_factory=list)
    frames_per_sample: int = Field(default=1, ge=1, description="Frames merged into each sample (maximum score, "
                                   "worst level) once a long run outgrew full resolution.")


class SignalTrace(ReportModel):
    """A physical signal a detector checked, frame by frame, against its bound or nominal band.

    Filled from the ``traces`` key of the detectors' score details
    (:mod:`taskmon.report.traces`); the report plots it with its unit.
    """

    detector: str
    name: str = Field(description="The expectation or region check (what a failure-mode signature names).")
    label: str = Field(description="What was measured (a signal such as 'wrench.fz', or a region statistic).")
    unit: str = ""
    kind: Literal["bound", "band"] = Field(description="'bound': a limit from the task YAML; 'band': a nominal "
                                           "mean +- spread learned from nominal trials.")
    when: str | None = Field(default=None, description="For a bound: when it must hold (the YAML's 'when': "
                             "always, eventually, at_end).")
    times: list[float]
    values: list[float | None]
    lower: list[float | None] = Field(default_factory=list, description="Lowest acceptable value per sample.")
    upper: list[float | None] = Field(default_factory=list, description="Highest acceptable value per sample.")
    mean: list[float | None] = Field(default_factory=list, description="Nominal mean per sample (bands).")
    boxes: dict[str, list[float]] = Field(default_factory=dict, description="Frame -> region box [x0, y0, x1, y1] "
                                          "measured on that frame, in an image of image_size.")
    objects: dict[str, dict[str, list[float]]] = Field(
        default_factory=dict, description="Object checks: frame -> {object or region: box [x0, y0, x1, y1]} the "
        "check read on that frame (the object and what it is compared with), in an image of image_size.")
    image_size: list[int] | None = None
    actions: list[str] = Field(default_factory=list, description="Actions in which it was checked.")
    frames_per_sample: int = Field(default=1, ge=1)


class Segment(ReportModel):
    label: str
    start: float
    end: float
    start_frame: int
    end_frame: int
    confidence: float | None = None


class DetectorStall(ReportModel):
    """A detector call the monitor stopped waiting for: the frame was scored without it."""

    detector: str
    frame: int
    time: float | None = None
    waited_s: float = Field(description="How long the monitor waited before moving on.")
    call: str = Field(default="score", description="Which call stalled: score, action_ended, trial_ended, reset.")


class MonitorHealth(ReportModel):
    """How well the monitor itself ran."""

    frames: int
    stale_frames: int = 0
    scored_frames: int = Field(default=0, description="Frames on which at least one detector had an opinion.")
    rejected_observations: int = Field(default=0, description="Observations refused for a non-finite time.")
    monitor_errors: int = Field(default=0, description="Errors met around the monitor (by a behaviour-tree "
                                "guard or a live node) on ticks that were therefore not monitored.")
    degraded: dict[str, str] = Field(default_factory=dict, description="Detector -> why it was isolated.")
    stalls: list[DetectorStall] = Field(default_factory=list)
    nan_readings: dict[str, int] = Field(default_factory=dict, description="Stream -> frames with NaN readings.")
    warnings: list[str] = Field(default_factory=list)


class Timings(ReportModel):
    """Mean milliseconds per frame, per detector and per shared feature."""

    detectors_ms: dict[str, float] = Field(default_factory=dict)
    features_ms: dict[str, float] = Field(default_factory=dict)
    frame_ms: float | None = None


class GroundTruth(ReportModel):
    """Labels recorded with the trial, shown beside the verdicts when known."""

    outcome: int | None = None
    outcome_name: str | None = None
    anomalies: list[tuple[int, int]] = Field(default_factory=list)


class Artifact(ReportModel):
    """A file written next to the report: key frames, classifier crops, the annotated video."""

    kind: str
    path: str
    caption: str = ""
    action: str | None = None


class Report(ReportModel):
    """Failure report of one trial."""

    schema_version: Literal[1] = REPORT_SCHEMA_VERSION
    taskmon_version: str
    task: str
    trial: str
    verdict: str = Field(description="'nominal' or the failure mode of the first failed action.")
    failed_action: str | None = None
    onset: float | None = None
    confidence: float = Field(ge=0, le=1)
    confidence_calibrated: bool = Field(default=False, description="The confidence is a probability calibrated "
                                        "on held-out trials (see docs/monitor.md), not a raw score.")
    summary: str = ""
    actions: list[ActionReport]
    trial_evidence: list[DetectorEvidence] = Field(default_factory=list,
                                                   description="Verdicts given for the whole trial.")
    scores: ScoreTimeline | None = None
    human_actions: list[Segment] = Field(default_factory=list)
    predicted_human_actions: list[Segment] = Field(
        default_factory=list,
        description="Human actions as a detector predicted them online, frame by frame, with the mean "
        "confidence per segment (from the segmentation detector's trial_ended details['human_actions']).")
    health: MonitorHealth
    timings: Timings = Field(default_factory=Timings)
    ground_truth: GroundTruth | None = None
    artifacts: list[Artifact] = Field(default_factory=list)
    traces: list[SignalTrace] = Field(default_factory=list, description="Physical signals the detectors checked, "
                                      "against their bounds or nominal bands, for the evidence plots.")


def load_report(path: str | Path) -> Report:
    """Read a saved ``report.json`` (or a folder holding one); a bad file is one :class:`ReportError` line."""
    path = Path(path)
    if path.is_dir():
        path = path / "report.json"
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ReportError(f"{path}: no such report file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ReportError(f"{path}: cannot read: {exc}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ReportError(f"{path}:{exc.lineno}:{exc.colno}: not JSON: {exc.msg}") from None
    if not isinstance(data, dict):
        raise ReportError(f"{path}: expected a JSON object (a taskmon report), got {type(data).__name__}")
    version = data.get("schema_version")
    if version != REPORT_SCHEMA_VERSION:
        raise ReportError(f"{path}: schema_version: expected {REPORT_SCHEMA_VERSION} (a taskmon report), "
                          f"got {version!r}")
    try:
        return Report.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "(top level)"
        more = f" (and {exc.error_count() - 1} more problems)" if exc.error_count() > 1 else ""
        raise ReportError(f"{path}: {where}: {first.get('msg', 'invalid')}{more}") from None
