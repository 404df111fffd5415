"""Offline monitoring: replay a recorded trial through the streaming monitor.

Offline is not a second implementation: it is the streaming loop fed with
recorded observations and the recorded clock, so what ``taskmon monitor``
reports on a recording is what the robot would have seen live. The report
additionally carries what only a recording knows: its ground truth and the
human actions.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

from taskmon.detectors.contract import Detector
from taskmon.detectors.frames import needs_frames
from taskmon.features.store import trial_key
from taskmon.monitor.monitor import FrameVerdict, Monitor
from taskmon.observation import ActionTracker, observations_from_trial
from taskmon.report.model import GroundTruth, Report, Segment
from taskmon.task.model import TaskModel
from taskmon.tracking.timeline import PredictedTimelineTracker, tracker_for  # noqa: F401  (re-exported)
from taskmon.trial.trial import Trial, action_segments


def monitor_trial(task: TaskModel, detectors: Sequence[Detector], trial: Trial, *,
                  tracker: ActionTracker | None = None, expected_durations: Mapping[int, float] | None = None,
                  on_frame: Callable[[FrameVerdict], None] | None = None, with_frames: bool | None = None,
                  **monitor_options: Any) -> Report:
    """Monitor a recorded trial and return its report (``monitor_options`` go to :class:`Monitor`).

    ``on_frame`` sees every :class:`FrameVerdict` (``taskmon eval`` collects
    per-frame scores this way). The trial's tracker gets ``expected_durations``,
    by default the ones the detectors were fitted with.
    """
    if expected_durations is None:
        expected_durations = learned_durations(detectors)
    monitor = Monitor(task, detectors, tracker or tracker_for(task, trial, expected_durations),
                      trial_name=trial.name, **monitor_options)
    return run_monitor(monitor, trial, on_frame=on_frame, with_frames=with_frames)


def run_monitor(monitor: Monitor, trial: Trial, *, on_frame: Callable[[FrameVerdict], None] | None = None,
                with_frames: bool | None = None) -> Report:
    """Feed a recorded trial through a built monitor and return its report (the body of :func:`monitor_trial`,
    for callers that keep the monitor to read more than the report)."""
    task, detectors = monitor.task, monitor.detectors
    frames = needs_frames(detectors) if with_frames is None else with_frames
    shared = monitor.frames.cache.store is not None  # inside shared_features: features kept between runs
    if shared:
        monitor.frames.reset(f"{trial_key(trial)}|{'frames' if frames else 'no-frames'}")
    for observation in observations_from_trial(trial, with_frames=frames):
        verdict = monitor.step(observation)
        if on_frame is not None:
            on_frame(verdict)
    if shared:
        monitor.frames.finish(trial.n_frames)
    report = monitor.finish()
    return attach_recording(report, task, trial)


def learned_durations(detectors: Sequence[Detector]) -> dict[int, float]:
    """The expected action durations the detectors were fitted with (the first detector that has them)."""
    for detector in detectors:
        durations = getattr(detector, "expected_durations", None)
        if durations:
            return dict(durations)
    return {}


def attach_recording(report: Report, task: TaskModel, trial: Trial) -> Report:
    """Add what the recording knows: ground truth and human action segments."""
    labels = trial.labels
    if labels.outcome is not None or labels.anomalies:
        name = labels.outcome_name or (task.outcome_names().get(labels.outcome) if labels.outcome is not None
                                       else None)
        report.ground_truth = GroundTruth(outcome=labels.outcome, outcome_name=name,
                                          anomalies=[(int(s), int(e)) for s, e in labels.anomalies])
    if trial.human_actions is not None and len(trial.human_actions) == trial.n_frames:
        names = {h.id: h.name for h in task.human_actions}
        report.human_actions = [
            Segment(label=names.get(hid, f"human_{hid}"), start=float(trial.frame_times[s]),
                    end=float(trial.frame_times[e]), start_frame=s, end_frame=e)
            for hid, s, e in action_segments(trial.human_actions)]
    return report
