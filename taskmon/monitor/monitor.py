"""The streaming runtime monitor: one observation in, one verdict out.

``Monitor(task, detectors)`` is fed observations one at a time
(:meth:`Monitor.step`) and returns a :class:`FrameVerdict` for each; at the
end of the trial :meth:`Monitor.finish` returns the :class:`Report`. The
same loop runs online (a robot feeding live observations) and offline
(:func:`taskmon.monitor.offline.monitor_trial` replaying a recording with
its recorded clock): time comes from the observations, never from the wall
clock. ``perf_counter`` only measures how long detectors take, for the
timings and the too-slow budget.

The monitor must keep running whatever a plugin does. A detector that
raises, or that is over its time budget for several consecutive frames, is
isolated for the rest of the trial and reported as degraded. Missing or
late inputs make the frame's level ``stale``; NaN readings are counted per
stream. Memory is bounded: per-action summaries are incremental and the
score timeline is decimated past its capacity.
"""

from __future__ import annotations

import math
import time as _time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from taskmon.common import MONITORED_FRACTION, NOMINAL, UNKNOWN_FAILURE, UNMONITORED, Level
from taskmon.detectors.contract import Detector, DetectorScore, FrameContext, Score
from taskmon.detectors.frames import FrameLoop
from taskmon.errors import PluginError
from taskmon.features.cache import Feature, FeatureCache
from taskmon.monitor.action_summary import ActionTally
from taskmon.monitor.fusion import (
    Fired,
    FusionConfig,
    Lasting,
    choose_failure_mode,
    expectation_names,
    failure_confidence,
    fuse,
)
from taskmon.monitor.history import ScoreHistory
from taskmon.monitor.identification import Held
from taskmon.monitor.learned import Identification
from taskmon.monitor.watchdog import Busy, CallRunner, Stalled
from taskmon.observation import ActionState, ActionTracker, Observation
from taskmon.report.model import (
    ActionReport,
    Artifact,
    DetectorEvidence,
    DetectorStall,
    MonitorHealth,
    Report,
    Segment,
    Timings,
)
from taskmon.report.traces import TraceRecorder
from taskmon.task.model import TaskModel
from taskmon.tracking.timeline import TimelineTracker
from taskmon.trial.trial import GRIPPER, JOINT_POSITIONS, JOINT_VELOCITIES, TACTILE, WRENCH
from taskmon.version import __version__

#: Task-YAML modality -> (observation attribute, sensor_times key).
MODALITY_INPUTS: dict[str, tuple[str, str]] = {
    "video": ("frame", "video"),
    "joints": ("joint_positions", JOINT_POSITIONS),
    "wrench": ("wrench", WRENCH),
    "gripper": ("gripper", GRIPPER),
    "tactile": ("tactile", TACTILE),
}
#: Streams whose readings are checked for NaN.
NAN_STREAMS = (JOINT_POSITIONS, JOINT_VELOCITIES, WRENCH, GRIPPER, TACTILE)
WARN_FRACTION = 0.8  # a fused score this close to the threshold is a warning
#: Default per-frame time budget of one detector, in milliseconds.
DEFAULT_MAX_DETECTOR_MS = 1000.0
#: Default age in seconds past which a sensor reading makes the frame stale.
DEFAULT_STALE_AFTER_S = 0.5
#: Default wait in milliseconds after which a detector call that has not returned is cut off.
DEFAULT_STALL_AFTER_MS = 5000.0
#: Stalls after which a detector is isolated for the rest of the trial.
DEFAULT_MAX_STALLS = 3
#: Stall records kept in the report's health.
MAX_STALL_RECORDS = 50


@dataclass
class FrameVerdict:
    """The monitor's answer for one observation."""

    time: float
    index: int
    action: ActionState
    level: Level
    fused: float  # fused normalised score, NaN when no detector had an opinion
    scores: dict[str, DetectorScore]
    verdict: str = NOMINAL  # of the current action so far: nominal or a failure mode
    alarm: bool = False  # the fused score is at or above the threshold on this frame
    onset: float | None = None  # when the current action's failure began
    explanation: str | None = None  # set once the current action has failed
    stale_inputs: tuple[str, ...] = ()
    degraded: tuple[str, ...] = ()  # detectors isolated so far

    @property
    def failed(self) -> bool:
        return self.verdict != NOMINAL


@dataclass
class _DetectorRun:
    """Runtime bookkeeping of one detector in one trial."""

    detector: Detector
    modalities: tuple[str, ...]  # the ones it needs (Detector.needed_modalities), not the optional ones
    runner: CallRunner
    scored: int = 0
    stalls: int = 0
    busy_frames: int = 0
    seconds: float = 0.0
    over_budget: int = 0
    consecutive_over: int = 0
    calls: int = 0
    degraded: str | None = None


@dataclass
class _InputHealth:
    nan: dict[str, int] = field(default_factory=dict)
    missing: dict[str, int] = field(default_factory=dict)
    late: dict[str, int] = field(default_factory=dict)


def _named_score(action: ActionReport) -> float:
    """How strongly the evidence of a failed action points to the mode it was named."""
    return next((c.score for c in action.candidates if c.name == action.verdict), 0.0)


def _trial_failure(actions: Sequence[ActionReport], failed: Sequence[ActionReport],
                   checked: frozenset[tuple[str, float]] = frozenset(),
                   lasting: frozenset[str] = frozenset()) -> ActionReport:
    """The failed action that names the trial.

    The earliest failure a failure mode explains (an unexplained alarm names
    the trial only when nothing else does). An alarm that runs on through
    consecutive failed actions is one failure: it is named where a violated
    expectation of the task model backs the named mode (``checked``: the
    (name, start) of those actions; a book that tips at the end of the release
    and falls in the retract is a fall, not the motion anomaly the release saw
    first), by the named mode's score among those; when none does, where it
    began (a push in the approach whose sway the place still sees is a push,
    however the place's motion scores).

    A passing failure (its mode not in ``lasting``) named on motion or detector
    scores alone leaves the world as it was; when a later alarm run names a
    lasting mode (``persists: true``) that a violated expectation backs, that
    one names the trial: it is what went wrong for good (a book that falls in
    the retract after a motion alarm in the approach). The earlier one stays
    in the report as its action's verdict.
    """
    runs: list[list[ActionReport]] = []
    run: list[ActionReport] = []
    for action in actions:
        if action.verdict in (NOMINAL, UNMONITORED) or action.consequence_of:
            if run:
                runs.append(run)
            run = []
            continue
        run.append(action)
    if run:
        runs.append(run)
    picks = []
    for run in runs:
        explained = [a for a in run if a.verdict != UNKNOWN_FAILURE]
        if explained:
            # ties: the earliest (max keeps the first)
            backed = [a for a in explained if (a.name, a.start) in checked]
            # where an expectation backs it, by score; on motion or detector scores alone, where it began
            picks.append(max(backed, key=_named_score) if backed else explained[0])
    if picks:
        first = picks[0]
        if (first.name, first.start) not in checked and first.verdict not in lasting:
            return next((p for p in picks[1:] if (p.name, p.start) in checked and p.verdict in lasting), first)
        return first
    return min(failed, key=lambda a: a.onset if a.onset is not None else a.end)


class Monitor:
    """Streaming monitor of one trial (create a new one, or call :meth:`reset`, per trial).

    ``max_detector_ms`` is the per-frame time budget of each detector
    (None or 0: no budget); a detector over budget on ``slow_frames``
    consecutive frames (after ``warmup_frames``) is isolated, one slow frame
    is not enough. ``stale_after_s``: a reading older than this makes the
    frame stale. ``history_frames``: full-resolution capacity of the score
    timeline kept for the report. ``max_actions``: action reports kept; past
    it the oldest nominal ones are dropped (counted in the health warnings),
    failed ones are kept first. ``timer`` measures detector run time
    (``time.perf_counter``; injectable for tests).

    ``stall_after_ms``: a detector call that has not returned after this
    long is cut off (:mod:`taskmon.monitor.watchdog`): the frame is scored
    without it, the stall is recorded in the report's health, and after
    ``max_stalls`` stalls the detector is isolated (None: calls run inline,
    no watchdog). Observations with a non-finite time are rejected and
    counted; time going backwards makes the frame stale.
    """

    def __init__(self, task: TaskModel, detectors: Sequence[Detector], tracker: ActionTracker | None = None, *,
                 trial_name: str = "stream", max_detector_ms: float | None = DEFAULT_MAX_DETECTOR_MS, slow_frames: int = 10,
                 warmup_frames: int = 3, stale_after_s: float = DEFAULT_STALE_AFTER_S, history_frames: int = 20000,
                 max_actions: int = 5000,
                 fusion: FusionConfig | None = None, feature_classes: dict[str, type[Feature]] | None = None,
                 timer: Callable[[], float] = _time.perf_counter,
                 artifacts_dir: str | Path | None = None,
                 stall_after_ms: float | None = DEFAULT_STALL_AFTER_MS,
                 max_stalls: int = DEFAULT_MAX_STALLS, identification: Identification | None = None) -> None:
        names = [d.instance_name for d in detectors]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise PluginError(f"two detectors share the instance name {duplicates[0]!r}; give each a 'name:'")
        self.task = task
        #: learned identifier and confidence calibration from ``fit`` (taskmon.monitor.learned), if any
        self.identification = identification or Identification()
        self.detectors = list(detectors)
        self.tracker: ActionTracker = tracker if tracker is not None else TimelineTracker(task)
        self.trial_name = trial_name
        self.max_detector_s = None if not max_detector_ms else float(max_detector_ms) / 1000.0
        self.slow_frames = max(int(slow_frames), 1)
        self.warmup_frames = max(int(warmup_frames), 0)
        self.stale_after_s = float(stale_after_s)
        self.fusion = fusion or FusionConfig.from_task(task, self.detectors)
        self.timer = timer
        self.stall_after_s = None if not stall_after_ms else float(stall_after_ms) / 1000.0
        self.max_stalls = max(int(max_stalls), 1)
        self._runs: dict[str, _DetectorRun] = {}
        self.artifacts_dir = Path(artifacts_dir) if artifacts_dir is not None else None
        needed = list(dict.fromkeys(f for d in self.detectors for f in getattr(d, "features", ())))
        self.cache = FeatureCache(task, needed, classes=feature_classes)
        self.frames = FrameLoop(task, self.cache, self.tracker, self.artifacts_dir)
        self._history_frames = history_frames
        self.max_actions = max(int(max_actions), 1)
        self.reset()

    # -- trial lifecycle ------------------------------------------------------------------
    def reset(self, trial_name: str | None = None) -> None:
        """Start a new trial: forget every per-trial state (detectors, features, tracker)."""
        if trial_name is not None:
            self.trial_name = trial_name
        for run in self._runs.values():
            run.runner.close()
        # a detector is skipped on a frame only when one of its *needed* modalities is missing
        self._runs = {d.instance_name: _DetectorRun(d, tuple(d.needed_modalities()),
                                                    CallRunner(d.instance_name, self.stall_after_s))
                      for d in self.detectors}
        self._types = {d.instance_name: d.name for d in self.detectors}
        for run in self._runs.values():
            self._guarded(run, "reset", run.detector.reset)
        self.frames.reset()
        self.history = ScoreHistory(list(self._runs), capacity=self._history_frames)
        self._inputs = _InputHealth()
        self._actions: list[ActionReport] = []
        self._dropped_actions = 0
        self._current: ActionTally | None = None
        self._current_key: tuple[Any, ...] | None = None
        self._last_context: FrameContext | None = None
        self._last_time: float | None = None
        self._backwards = 0
        self._frames = 0
        self._stale_frames = 0
        self._outside_frames = 0
        self._step_seconds = 0.0
        self._warnings: list[str] = []
        self._trial_evidence: list[DetectorEvidence] = []
        self._trial_scores: dict[str, DetectorScore] = {}
        self._artifacts: list[Artifact] = []
        self._traces = TraceRecorder()  # physical signals behind the scores, for the report's evidence plots
        self._stalls: list[DetectorStall] = []
        self._rejected = 0
        self._errors = 0
        self._scored_frames = 0
        self._objects_seen: set[str] = set()
        self._object_boxes_seen = False
        self._last_action: ActionState | None = None
        self._held: dict[str, Held] = {}  # expectations checked and held in finished actions
        #: (name, start) of failed actions whose named mode a violated expectation backs (not motion alone)
        self._checked: set[tuple[str, float]] = set()
        self._expectation_names = self.task.expectation_names()
        #: (action, evidence features) of each failed action: what fit trains the learned identifier on
        self.failed_evidence: list[tuple[str, dict[str, float]]] = []
        #: (start, end) of each failed action of ``failed_evidence`` (fit picks the one the labels point to)
        self.failed_spans: list[tuple[float, float]] = []
        self._lasting: Lasting | None = None  # a confirmed failure whose effect lasts (FailureMode.persists)
        self._lasting_key: tuple[Any, ...] | None = None  # the action it was confirmed in
        self._reportable: dict[str, frozenset[str]] = {}  # per detector: the check names it can report
        for name, run in self._runs.items():
            try:
                self._reportable[name] = frozenset(run.detector.signature_names())
            except Exception:  # noqa: BLE001 - a plugin's listing must not stop the monitor
                self._reportable[name] = frozenset({name})
        self._finished = False

    def record_error(self, message: str) -> None:
        """A tick that could not be monitored (the caller failed around the monitor): counted in health."""
        self._errors += 1
        self._warn(f"monitoring error: {message}")

    @property
    def degraded(self) -> dict[str, str]:
        """Detector -> why it was isolated."""
        return {name: run.degraded for name, run in self._runs.items() if run.degraded}

    @property
    def actions(self) -> list[ActionReport]:
        """Reports of the actions finished so far."""
        return list(self._actions)

    # -- one frame ------------------------------------------------------------------------
    def step(self, observation: Observation) -> FrameVerdict:
        """Score one observation; returns the frame's verdict."""
        if self._finished:
            raise RuntimeError("Monitor.step after finish(): call reset() to monitor a new trial")
        began = self.timer()
        try:
            t = float(observation.time)
        except (TypeError, ValueError):
            t = math.nan
        if not math.isfinite(t):
            return self._rejected_frame(observation)
        # a live source may not number its observations: then the monitor counts them
        index = int(observation.index) if observation.index or self._frames == 0 else self._frames
        backwards = self._last_time is not None and t < self._last_time
        if backwards:
            self._backwards += 1
        self._last_time = t
        self._frames += 1
        if observation.object_boxes:
            self._object_boxes_seen = True
            self._objects_seen.update(observation.object_boxes)
        bad_streams = self._count_nan(observation)
        action = self.frames.track(observation)
        key = (action.id, action.index_in_trial, action.start_time) if action.known else None
        if key != self._current_key:
            self._end_action()
            self._current_key = key
            if action.known:
                if self._lasting is not None and action.name in self._lasting.mode.repaired_by:
                    self._lasting = self._lasting_key = None  # a recovery action repairs the lasting failure
                active = frozenset(n for name, names in self._reportable.items() if name not in self.degraded
                                   for n in names)
                self._current = ActionTally(self.task, action, t, index, self._types, self.fusion.min_duration_s,
                                            held=self._held, reportable=active, consequence=self._lasting,
                                            identifier=self.identification.identifier)
                for name in self.degraded:
                    self._current.mark_degraded(name)
        if not action.known:
            self._outside_frames += 1

        context = self.frames.context(observation, action)
        missing = self._missing_inputs(observation, bad_streams)
        scores: dict[str, DetectorScore] = {}
        stale_inputs: set[str] = set()
        for name, run in self._runs.items():
            if run.degraded:
                continue
            lacking = [m for m in run.modalities if m in missing]
            if lacking:
                stale_inputs.update(lacking)
                continue
            score = self._score(run, context)
            if score is not None:
                scores[name] = score
                if score.details.extras:
                    self._traces.add(name, t, index, score.details.extras, action.name)
        try:
            self.frames.end_frame()
        except Exception as exc:  # noqa: BLE001 - a feature plugin must not stop the monitor
            self._warn(f"feature cache failed at frame {index}: {type(exc).__name__}: {exc}")
        self._last_context = context

        fused = fuse({n: s.normalised for n, s in scores.items()}, self.fusion)
        self._scored_frames += int(math.isfinite(fused))
        if self._lasting is not None:  # the world stays wrong: the trial stays failed, whatever the detectors say
            fused = max(fused, 1.0) if math.isfinite(fused) else 1.0
        alarm = math.isfinite(fused) and fused >= 1.0
        if backwards:
            stale_inputs.add("clock")
        stale = bool(stale_inputs)
        self._stale_frames += int(stale)
        tally = self._current
        if tally is not None:
            tally.add_frame(action, t, index, fused, scores, stale)
        failed = tally is not None and tally.failed
        if failed and self._lasting is None:
            self._hold_if_lasting(tally, tally.verdict().verdict, self._current_key_of(tally))
        if stale:
            level = Level.STALE
        elif alarm and failed:
            level = Level.ERROR
        elif alarm or any(s.alarm for s in scores.values()) or (math.isfinite(fused) and fused >= WARN_FRACTION):
            level = Level.WARN
        else:
            level = Level.OK
        self.history.append(t, fused, [scores[n].normalised if n in scores else math.nan for n in self._runs], level)
        verdict = NOMINAL
        explanation = onset = None
        if tally is not None and failed:
            decided = tally.verdict()
            verdict, explanation, onset = decided.verdict, decided.explanation, decided.onset
        self._step_seconds += self.timer() - began
        self._last_action = action
        return FrameVerdict(time=t, index=index, action=action, level=level, fused=fused, scores=scores,
                            verdict=verdict, alarm=alarm, onset=onset, explanation=explanation,
                            stale_inputs=tuple(sorted(stale_inputs)), degraded=tuple(self.degraded))

    def _rejected_frame(self, observation: Observation) -> FrameVerdict:
        """An observation with a non-finite time: not monitored, counted, answered as a stale frame."""
        self._rejected += 1
        action = self._last_action or ActionState(id=None, name=None, start_time=math.nan, elapsed=0.0)
        tally = self._current
        verdict, explanation, onset = NOMINAL, None, None
        if tally is not None and tally.failed:
            decided = tally.verdict()
            verdict, explanation, onset = decided.verdict, decided.explanation, decided.onset
        return FrameVerdict(time=math.nan, index=int(getattr(observation, "index", 0) or 0), action=action,
                            level=Level.STALE, fused=math.nan, scores={}, verdict=verdict, onset=onset,
                            explanation=explanation, stale_inputs=("clock",), degraded=tuple(self.degraded))

    def _stalled(self, run: _DetectorRun, what: str, context: FrameContext | None, error: Stalled) -> None:
        if isinstance(error, Busy):
            return
        run.stalls += 1
        if len(self._stalls) < MAX_STALL_RECORDS:
            self._stalls.append(DetectorStall(
                detector=run.detector.instance_name, frame=context.index if context is not None else -1,
                time=context.time if context is not None else None, waited_s=float(self.stall_after_s or 0.0),
                call=what))
        if run.stalls >= self.max_stalls:
            where = f" (last at frame {context.index}, t = {context.time:.2f} s)" if context is not None else ""
            self._degrade(run, f"stalled: {run.stalls} calls cut off after {self.stall_after_s:g} s each{where}")

    def _feature_seconds(self) -> float:
        return sum(self.cache.compute_seconds.values()) if self.cache.compute_seconds else 0.0

    def _score(self, run: _DetectorRun, context: FrameContext) -> DetectorScore | None:
        features_before = self._feature_seconds()
        start = self.timer()
        try:
            score = run.runner(run.detector.score, context)
            if score is not None and not isinstance(score, DetectorScore):
                raise TypeError(f"score() returned {type(score).__name__}, expected DetectorScore or None")
        except Busy:  # the call cut off earlier still runs: skip this frame, isolate it if it never comes back
            run.busy_frames += 1
            if run.busy_frames >= self.slow_frames:
                self._degrade(run, f"stalled: a call cut off after {self.stall_after_s:g} s had still not returned "
                                   f"{run.busy_frames} frames later (frame {context.index}, t = {context.time:.2f} s)")
            return None
        except Stalled as exc:  # cut off: this frame is scored without it
            self._stalled(run, "score", context, exc)
            return None
        except Exception as exc:  # noqa: BLE001 - isolate the plugin, keep monitoring
            self._degrade(run, f"raised {type(exc).__name__}: {exc} at frame {context.index} "
                               f"(t = {context.time:.2f} s)")
            return None
        # shared features are computed lazily by the first detector asking: they are timed (and reported)
        # on their own, so they do not count against that detector's budget
        elapsed = self.timer() - start
        if self.timer is _time.perf_counter:  # the cache times features with perf_counter too
            elapsed = max(elapsed - (self._feature_seconds() - features_before), 0.0)
        run.calls += 1
        run.busy_frames = 0
        run.seconds += elapsed
        if score is not None:
            run.scored += 1
        if self.max_detector_s is not None and run.calls > self.warmup_frames:
            if elapsed > self.max_detector_s:
                run.over_budget += 1
                run.consecutive_over += 1
                if run.consecutive_over >= self.slow_frames:
                    self._degrade(run, f"too slow: over its {self.max_detector_s * 1000:.0f} ms budget on "
                                       f"{run.consecutive_over} consecutive frames (last {elapsed * 1000:.0f} ms, "
                                       f"frame {context.index}, t = {context.time:.2f} s)")
                    return None
            else:
                run.consecutive_over = 0
        return score

    def _degrade(self, run: _DetectorRun, reason: str) -> None:
        if run.degraded:
            return
        run.degraded = reason
        if self._current is not None:
            self._current.mark_degraded(run.detector.instance_name)

    def _guarded(self, run: _DetectorRun, what: str, call: Callable[..., Any], *args: Any) -> Any:
        if run.degraded:
            return None
        try:
            return run.runner(call, *args)
        except Stalled as exc:
            context = next((a for a in args if isinstance(a, FrameContext)), None)
            self._stalled(run, what, context, exc)
            return None
        except Exception as exc:  # noqa: BLE001
            self._degrade(run, f"{what}() raised {type(exc).__name__}: {exc}")
            return None

    def _calibrated(self, run: _DetectorRun, raw: Any, action_id: int | None, what: str) -> DetectorScore | None:
        if raw is None:
            return None
        if isinstance(raw, DetectorScore):
            return raw
        if not isinstance(raw, (Score, int, float)):
            self._degrade(run, f"{what}() returned {type(raw).__name__}, expected a Score")
            return None
        if isinstance(raw, Score) and raw.details.artifacts:
            self._collect_artifacts(run, raw.details.artifacts)
        return self._guarded(run, what, run.detector.calibrated, raw, action_id)

    def _note_held(self, tally: ActionTally, report: ActionReport) -> None:
        """Remember the finished action's expectations that were checked and held (for the ranking)."""
        if report.verdict == UNMONITORED or tally.state.id is None:
            return
        action = self.task.action_by_id(tally.state.id)
        if action is None:
            return
        active = {n for name, names in self._reportable.items() if name not in self.degraded for n in names}
        violated = tally.violated()
        for expectation in action.expectations:
            if expectation.name in active and expectation.name not in violated \
                    and expectation.name not in tally.unchecked:
                self._held.setdefault(expectation.name, Held(action=report.name, end=report.end))

    @staticmethod
    def _current_key_of(tally: ActionTally) -> tuple[Any, ...]:
        state = tally.state
        return (state.id, state.index_in_trial, state.start_time)

    def _hold_if_lasting(self, tally: ActionTally, verdict: str, key: tuple[Any, ...] | None) -> None:
        """A confirmed failure of a mode that ``persists``: hold the trial failed from here on."""
        if tally.consequence is not None:
            return  # already the consequence of an earlier lasting failure
        mode = self.task.failure_mode_by_name(verdict)
        named = next((c for c in tally.verdict().candidates if c.mode.name == verdict), None)
        if named is not None and named.held:
            return  # a check it lists held: do not hold the world wrong on contested evidence
        if mode is not None and mode.persists:
            self._lasting = Lasting(mode, tally.name, tally.onset[0])
            self._lasting_key = key

    def _absent_objects(self) -> list[str]:
        """One line per object a region of interest names that no observation of this trial had a box for."""
        named: dict[str, list[str]] = {}
        for action in self.task.actions:
            for roi in action.rois:
                for name in getattr(roi, "objects", None) or ():
                    named.setdefault(name, []).append(f"{action.name}.{roi.name}")
        missing = {name: where for name, where in named.items() if name not in self._objects_seen}
        if not missing or not self._frames:
            return []
        if not self._object_boxes_seen:
            return [f"the trial has no object boxes: the regions of interest that follow objects "
                    f"({', '.join(sorted(missing))}) could not be placed"]
        return [f"object '{name}' (regions {', '.join(dict.fromkeys(where))}) has no box on any frame of this "
                f"trial: check the object name against the trial's object_boxes.json"
                for name, where in sorted(missing.items())]

    def _predicted_human_actions(self) -> list[Segment]:
        """What the person did, frame by frame, when a detector predicted it (segmentation nets)."""
        for name, score in self._trial_scores.items():
            segments = score.details.human_actions
            if segments:
                try:
                    return [Segment.model_validate(s) for s in segments]
                except Exception as exc:  # noqa: BLE001 - a malformed list degrades the report only
                    self._warn(f"{name}: ignored malformed human_actions ({type(exc).__name__}: {exc})")
        return []

    def _collect_artifacts(self, run: _DetectorRun, items: Any) -> None:
        """Files a detector wrote for the report; paths relative to the report folder when inside it."""
        try:
            for item in items:
                artifact = Artifact.model_validate(item)
                path = Path(artifact.path)
                if self.artifacts_dir is not None and path.is_absolute():
                    try:
                        artifact.path = str(path.relative_to(self.artifacts_dir.resolve()))
                    except ValueError:
                        try:
                            artifact.path = str(path.relative_to(self.artifacts_dir))
                        except ValueError:
                            pass
                self._artifacts.append(artifact)
        except Exception as exc:  # noqa: BLE001 - a malformed list degrades the report, not the run
            self._warn(f"{run.detector.instance_name}: ignored malformed artifacts ({type(exc).__name__}: {exc})")

    # -- inputs ---------------------------------------------------------------------------
    def _count_nan(self, observation: Observation) -> set[str]:
        bad: set[str] = set()
        for stream in NAN_STREAMS:
            value = observation.value_of(stream)
            if value is None:
                continue
            # one reduction: a sum is NaN or infinite exactly when some reading is (or it overflows: also bad)
            total = float(value) if isinstance(value, (int, float)) else float(np.sum(value))
            if not math.isfinite(total):
                bad.add(stream)
                self._inputs.nan[stream] = self._inputs.nan.get(stream, 0) + 1
        return bad

    def _missing_inputs(self, observation: Observation, bad_streams: set[str]) -> set[str]:
        """Modalities that are absent, NaN, or older than ``stale_after_s`` on this frame."""
        missing: set[str] = set()
        needed = {m for run in self._runs.values() if not run.degraded for m in run.modalities}
        for modality in needed:
            if modality not in MODALITY_INPUTS:
                continue
            attribute, stream = MODALITY_INPUTS[modality]
            if getattr(observation, attribute, None) is None or stream in bad_streams:
                missing.add(modality)
                self._inputs.missing[modality] = self._inputs.missing.get(modality, 0) + 1
                continue
            read_at = observation.sensor_times.get(stream)
            if read_at is None:
                continue  # no timestamp given: trust the reading
            if not math.isfinite(read_at) or observation.time - read_at > self.stale_after_s:
                missing.add(modality)
                self._inputs.late[modality] = self._inputs.late.get(modality, 0) + 1
        return missing

    def _warn(self, message: str) -> None:
        if len(self._warnings) < 50 and message not in self._warnings:
            self._warnings.append(message)

    # -- action and trial ends ------------------------------------------------------------
    def _end_action(self) -> None:
        tally, self._current = self._current, None
        if tally is None:
            return
        context = self._last_context
        ended = ActionState(id=tally.state.id, name=tally.state.name, start_time=tally.start,
                            elapsed=tally.end - tally.start, progress=tally.state.progress,
                            predicted=tally.state.predicted, confidence=tally.state.confidence,
                            index_in_trial=tally.state.index_in_trial)
        end_scores: dict[str, DetectorScore] = {}
        for name, run in self._runs.items():
            if run.degraded or context is None:
                continue
            raw = self._guarded(run, "action_ended", run.detector.action_ended, ended, context)
            score = self._calibrated(run, raw, ended.id, "action_ended")
            if score is not None:
                end_scores[name] = score
        for name in self.degraded:
            tally.mark_degraded(name)
        if end_scores:
            tally.add_end_scores(fuse({n: s.normalised for n, s in end_scores.items()}, self.fusion), end_scores)
        report = tally.report()
        self._note_held(tally, report)
        if tally.failed:
            named = next((c for c in tally.verdict().candidates if c.mode.name == report.verdict), None)
            if named is not None and any(m in self._expectation_names for m in named.matched):
                self._checked.add((report.name, report.start))
        if tally.failed and tally.consequence is None and len(self.failed_evidence) < self.max_actions:
            self.failed_evidence.append((report.name, dict(tally.verdict().features)))
            self.failed_spans.append((report.start, report.end))
        if self._lasting_key is not None and self._lasting_key == self._current_key_of(tally):
            self._lasting = self._lasting_key = None  # decided again on all of the action's evidence below
        if self._lasting is None and report.verdict not in (NOMINAL, UNMONITORED, UNKNOWN_FAILURE):
            self._hold_if_lasting(tally, report.verdict, self._current_key_of(tally))
        earlier = next((a for a in self._actions if a.verdict != NOMINAL and a.verdict != UNKNOWN_FAILURE), None)
        if report.verdict == UNKNOWN_FAILURE and earlier is not None:
            report.explanation += (f" This may be a consequence of the earlier {earlier.verdict} during "
                                   f"'{earlier.name}'" + (f" at {earlier.onset:.2f} s." if earlier.onset is not None
                                                          else "."))
        self._actions.append(report)
        if len(self._actions) > self.max_actions:
            oldest = next((i for i, a in enumerate(self._actions) if a.verdict == NOMINAL), 0)
            del self._actions[oldest]
            self._dropped_actions += 1

    def finish(self) -> Report:
        """End the trial: close the running action, ask detectors for trial verdicts, build the report."""
        if self._finished:
            raise RuntimeError("Monitor.finish called twice: call reset() to monitor a new trial")
        self._end_action()
        for name, run in self._runs.items():
            if run.degraded:
                continue
            raw = self._guarded(run, "trial_ended", run.detector.trial_ended, self._last_context)
            score = self._calibrated(run, raw, None, "trial_ended")
            if score is not None:
                self._trial_scores[name] = score
        self._finished = True
        return self._report()

    def _report(self) -> Report:
        trial_evidence = [
            DetectorEvidence(detector=name, type=self._types[name], fired=score.alarm,
                             max_score=score.normalised if math.isfinite(score.normalised) else None,
                             mean_score=None, threshold=score.threshold if math.isfinite(score.threshold) else None,
                             failure_mode=score.failure_mode,
                             evidence=[score.evidence] if score.evidence else [],
                             first_alarm=None, degraded=False)
            for name, score in self._trial_scores.items()]
        for name, reason in self.degraded.items():
            trial_evidence.append(DetectorEvidence(detector=name, type=self._types[name], fired=False,
                                                   max_score=None, evidence=[reason], degraded=True))
        failed = [a for a in self._actions if a.verdict not in (NOMINAL, UNMONITORED)]
        unmonitored = [a for a in self._actions if a.verdict == UNMONITORED]
        verdict, failed_action, onset = NOMINAL, None, None
        if failed:
            first = _trial_failure(self._actions, failed, frozenset(self._checked),
                                   frozenset(m.name for m in self.task.failure_modes if m.persists))
            verdict, failed_action, onset, confidence = first.verdict, first.name, first.onset, first.confidence
            summary = (f"Failed: {first.verdict} during '{first.name}'"
                       + (f" at {first.onset:.2f} s" if first.onset is not None else "") + ". "
                       + first.explanation)
            later = list(dict.fromkeys(a.name for a in failed if a.consequence_of and a is not first))
            if later:
                summary += f" Its effect lasted: {', '.join(repr(n) for n in later)} ran in its consequence."
        elif any(s.alarm for s in self._trial_scores.values()):
            alarms = [s for s in self._trial_scores.values() if s.alarm]
            fired = [Fired(s.detector, 0.0, s.normalised, s.failure_mode, expectation_names(s.details),
                           (s.evidence,) if s.evidence else ()) for s in alarms]
            mode, how = choose_failure_mode(self.task, None, fired, allowed=self.task.failure_modes)
            verdict = mode.name if mode is not None else UNKNOWN_FAILURE
            confidence = failure_confidence(max(s.normalised for s in alarms), len(alarms), how)
            words = " ".join(s.evidence for s in alarms if s.evidence)
            summary = (f"Failed: {verdict}, from the trial-level verdict of {', '.join(s.detector for s in alarms)}. "
                       f"{words}" + (f" Recovery: {mode.recovery}" if mode is not None and mode.recovery else ""))
        elif unmonitored or (not self._actions and not self._trial_scores
                             and self._scored_frames < MONITORED_FRACTION * max(self._frames, 1)):
            verdict, confidence = UNMONITORED, 0.0
            if not self._frames:
                why = (f"no observation was monitored ({self._errors} monitoring errors, {self._rejected} "
                       f"observations rejected)")
            elif unmonitored:
                why = (f"{len(unmonitored)} of {len(self._actions)} actions were not monitored "
                       f"({', '.join(dict.fromkeys(a.name for a in unmonitored))})")
            else:
                why = f"only {self._scored_frames} of {self._frames} frames were scored"
            summary = f"Not monitored: {why}; taskmon cannot say the trial ran as expected. See the health section."
        else:
            confidence = min((a.confidence for a in self._actions), default=0.5)
            summary = (f"All {len(self._actions)} actions ran as expected." if self._actions
                       else "No action was tracked in this trial.")
        warnings = list(self._warnings)
        warnings.extend(self._absent_objects())
        if self._traces.malformed:
            warnings.append(f"{self._traces.malformed} malformed signal traces in score details were ignored")
        if self._dropped_actions:
            warnings.append(f"{self._dropped_actions} older action reports were dropped to bound memory "
                            f"(max_actions = {self.max_actions}); nominal ones go first")
        if self._backwards:
            warnings.append(f"observation time went backwards {self._backwards} times (clock or ordering problem); "
                            f"those frames are stale")
        if self._rejected:
            warnings.append(f"{self._rejected} observations rejected: their time was not a finite number")
        if self._outside_frames:
            warnings.append(f"{self._outside_frames} frames outside any known action (not in the action list)")
        for modality, count in sorted(self._inputs.missing.items()):
            warnings.append(f"{modality}: missing or NaN in {count} frames")
        for modality, count in sorted(self._inputs.late.items()):
            warnings.append(f"{modality}: older than {self.stale_after_s:g} s in {count} frames")
        frames = max(self._frames, 1)
        timings = Timings(
            detectors_ms={name: round(run.seconds / max(run.calls, 1) * 1000.0, 4) for name, run in self._runs.items()},
            features_ms={name: round(sec / frames * 1000.0, 4) for name, sec in self.cache.compute_seconds.items()},
            frame_ms=round(self._step_seconds / frames * 1000.0, 4))
        calibration = self.identification.confidence
        if calibration is not None and verdict != UNMONITORED:
            confidence = calibration(confidence)
        return Report(
            taskmon_version=__version__, task=self.task.task, trial=self.trial_name, verdict=verdict,
            failed_action=failed_action, onset=onset, confidence=round(float(min(max(confidence, 0.0), 1.0)), 4),
            confidence_calibrated=calibration is not None and verdict != UNMONITORED,
            summary=summary.strip(), actions=list(self._actions), trial_evidence=trial_evidence,
            scores=self.history.timeline() if self._frames else None,
            health=MonitorHealth(frames=self._frames, stale_frames=self._stale_frames,
                                 scored_frames=self._scored_frames, rejected_observations=self._rejected,
                                 monitor_errors=self._errors, degraded=self.degraded, stalls=list(self._stalls),
                                 nan_readings=dict(sorted(self._inputs.nan.items())), warnings=warnings),
            timings=timings, artifacts=list(self._artifacts), traces=self._traces.traces(),
            predicted_human_actions=self._predicted_human_actions())
