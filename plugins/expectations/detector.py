"""The ``expectations`` detector: the task YAML's symbolic expectations as a detector plugin.

It needs no training: everything it checks is written in the task model
(duration bounds, bounds on signals, temporal conditions, the action
graph). Its raw score is 0 while every expectation holds and ``1 + the
violation's relative margin`` (at most 5) when one does not, so its fixed
calibration (threshold 1, scale 1) makes any violation an alarm and keeps
the common scale's meaning: 0 nominal, >= 1 alarm.

``Score.details.violations`` lists the names of the violated
expectations (the YAML ``name``, or ``duration_too_long``,
``duration_too_short``, ``action_order``; object expectations, from
:mod:`taskmon_plugins.expectations.objects`, by their names too) so the fusion can match a failure
mode's ``signatures``; ``Score.details.items`` holds each violation with
its time, value, bound and margin. End-of-action checks (too short,
``at_end``, ``eventually`` on an action that ended before its deadline)
come from :meth:`action_ended` and :meth:`trial_ended`.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

from pydantic import Field
from taskmon_plugins.expectations.learning import (
    SignalSpans,
    learn_bounds,
    learned_expectations,
    ranges_from_spans,
    session_of,
    trial_extremes,
)
from taskmon_plugins.expectations.objects import ObjectChecker
from taskmon_plugins.expectations.rules import (
    ACTION_ORDER,
    DURATION_TOO_LONG,
    DURATION_TOO_SHORT,
    ExpectationChecker,
    Violation,
)

from taskmon.detectors.config import DetectorConfig
from taskmon.detectors.contract import (
    DEFAULT_TARGET_FPR,
    Calibration,
    Detector,
    FrameContext,
    ProgressCallback,
    Score,
    ScoreDetails,
    Threshold,
)
from taskmon.detectors.frames import replay_trial
from taskmon.errors import ModelFileError, TaskmonError
from taskmon.observation import ActionState
from taskmon.task.model import TaskModel
from taskmon.trial.trial import Trial

log = logging.getLogger(__name__)


def violations_score(violations: list[Violation]) -> Score:
    """One Score for a set of violations: the worst severity, every sentence, every name."""
    if not violations:
        return Score(value=0.0)
    names = list(dict.fromkeys(v.name for v in violations))
    return Score(value=max(v.severity for v in violations),
                 evidence="; ".join(v.sentence for v in violations),
                 failure_mode=None,
                 details=ScoreDetails(violations=names, items=[v.to_json() for v in violations]))


class ExpectationConfig(DetectorConfig):
    """Settings of the ``expectations`` detector."""

    check_order: bool = Field(default=True, description="Flag an action that starts out of the action graph's order.")
    check_durations: bool = Field(default=True, description="Flag an action that runs outside its duration bounds.")
    joint_names: list[str] = Field(default_factory=list,
                                   description="Joint names when the observations carry none (joint.<name> signals).")


class ExpectationDetector(Detector):
    """Checks the task's expectations, durations and action order at every frame."""

    name: ClassVar[str] = "expectations"
    version: ClassVar[str] = "1"
    modalities: ClassVar[tuple[str, ...]] = ("joints", "wrench", "gripper", "tactile")
    features: ClassVar[tuple[str, ...]] = ()
    per_action_thresholds: ClassVar[bool] = False
    config_model: ClassVar[type[DetectorConfig]] = ExpectationConfig
    config: ExpectationConfig

    def __init__(self, task: TaskModel, config: Mapping[str, Any] | None = None,
                 instance_name: str | None = None) -> None:
        super().__init__(task, config, instance_name)
        self.checker = ExpectationChecker(task, joint_names=tuple(self.config.joint_names),
                                          check_order=self.config.check_order,
                                          check_durations=self.config.check_durations)
        self.objects = ObjectChecker(task)  # the expectations about objects (object boxes)
        self.calibration = self.fixed_calibration()
        self.learned_bounds: dict[tuple[int, str], dict[str, float]] = {}
        self.bound_report: list[dict[str, Any]] = []
        # nothing to learn unless a bound says `learn`
        self.fitted = not any(True for _ in learned_expectations(task))

    def needed_modalities(self) -> tuple[str, ...]:
        """Only the modalities the task's expectations read (the class lists all the plugin can read)."""
        return tuple(self.checker.modalities)

    @staticmethod
    def fixed_calibration(target_fpr: float = DEFAULT_TARGET_FPR) -> Calibration:
        return Calibration(default=Threshold(threshold=1.0, scale=1.0), target_fpr=target_fpr)

    def fit(self, trials: Sequence[Trial], progress: ProgressCallback | None = None) -> None:
        """Measure the nominal trials against the signal bounds; place the ``learn`` ones.

        Everything else is written in the task. The nominal trials are
        replayed through the checker (with recording on) for each signal
        expectation's nominal extreme (:mod:`taskmon_plugins.expectations.learning`):
        a ``learn`` bound is placed beyond it, a written one is kept and its
        nominal margin reported (:meth:`fit_summary`, saved with the model).
        """
        has_signals = any(a.signal_expectations for a in self.task.actions)
        self.learned_bounds, self.bound_report = {}, []
        if has_signals and trials:
            extremes = []
            spans = []
            self.checker.set_bounds({})
            for i, trial in enumerate(trials):
                spans.append(SignalSpans(self.task, joint_names=tuple(self.config.joint_names)))
                extremes.append((session_of(trial), trial_extremes(self.task, self._recorded(trial, spans[-1]))))
                if progress is not None:
                    progress(i + 1, len(trials))
            self.learned_bounds, self.bound_report = learn_bounds(
                self.task, extremes, ranges_from_spans(s.spans() for s in spans))
            self.checker.set_bounds(self.learned_bounds)
            for row in self.bound_report:
                if row.get("warning"):
                    log.warning(f"{self.instance_name}: {row['warning']}")
        elif progress is not None:
            progress(len(trials), len(trials))
        unlearned = [e.name for e in learned_expectations(self.task)
                     if not any(k[1] == e.name for k in self.learned_bounds)]
        if unlearned:
            raise TaskmonError(f"detector {self.instance_name!r}: no nominal trial gave a reading for "
                               f"{', '.join(unlearned)} (bound: learn); its signal is missing from the trials")
        self.fitted = True

    def _recorded(self, trial: Trial, spans: SignalSpans | None = None
                  ) -> dict[tuple[int, str], list[tuple[float, float, float]]]:
        self.checker.record = {}
        try:
            for context in replay_trial(self.task, trial, expected_durations=self.expected_durations,
                                        with_frames=False, on_start=self.reset):
                self.score_frame(context)
                if spans is not None:  # the learned signals over the whole trial: their nominal range
                    spans.frame(context.observation)
            return self.checker.record
        finally:
            self.checker.record = None
            self.reset()

    def fit_summary(self) -> dict[str, Any]:
        """How close nominal trials came to each signal bound, and the bounds ``fit`` placed."""
        return {"bounds": list(self.bound_report)} if self.bound_report else {}

    def extra_state(self) -> dict[str, Any]:
        if not self.learned_bounds and not self.bound_report:
            return {}
        return {"learned_bounds": [{"action": a, "expectation": n, **b} for (a, n), b in self.learned_bounds.items()],
                "bounds": list(self.bound_report)}

    def load_extra_state(self, state: Mapping[str, Any]) -> None:
        self.learned_bounds = {(int(row["action"]), str(row["expectation"])):
                               {k: float(row[k]) for k in ("above", "below") if k in row}
                               for row in state.get("learned_bounds", [])}
        self.bound_report = list(state.get("bounds", []))
        missing = [e.name for e in learned_expectations(self.task)
                   if not any(k[1] == e.name for k in self.learned_bounds)]
        if missing and self.fitted:
            raise ModelFileError(f"learned bounds for {', '.join(missing)} (bound: learn) are missing; refit")
        self.checker.set_bounds(self.learned_bounds)

    def calibrate(self, nominal_trials: Sequence[Trial], target_fpr: float = DEFAULT_TARGET_FPR) -> Calibration:
        """Fixed thresholds: any violation is an alarm, whatever the nominal trials show."""
        self.calibration = self.fixed_calibration(target_fpr)
        return self.calibration

    def reset(self) -> None:
        self.checker.reset()
        self.objects.reset()

    def signature_names(self) -> frozenset[str]:
        """The instance name, every YAML expectation's name, and the built-in duration and order checks."""
        names = {e.name for action in self.task.actions for e in action.expectations}
        return frozenset({self.instance_name, *names, DURATION_TOO_LONG, DURATION_TOO_SHORT, ACTION_ORDER})

    def score_frame(self, context: FrameContext) -> Score:
        start = context.trial_start if context.trial_start else None
        score = violations_score(self.checker.frame(context.observation, context.action, start)
                                 + self.objects.frame(context.observation, context.action, start))
        readings = self.checker.readings + self.objects.readings
        if readings:  # each checked signal (and object predicate) against its bound, for the evidence plots
            score.details.extras["traces"] = readings
        return score

    def action_ended(self, action: ActionState, context: FrameContext | None) -> Score:
        end = None if context is None else context.time
        self.objects.unchecked = []
        found = self.checker.action_ended(end) + self.objects.action_ended(end)
        score = violations_score(found)
        score.details.extras["action"] = action.name
        score.details.unchecked = list(self.objects.unchecked)  # no opinion: the monitor counts them as not held
        return score

    def trial_ended(self, context: FrameContext | None) -> Score:
        self.objects.unchecked = []
        score = violations_score(self.checker.trial_ended() + self.objects.trial_ended())
        score.details.unchecked = list(self.objects.unchecked)  # of the action that ran when the trial ended
        return score
