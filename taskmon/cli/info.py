"""``taskmon info TRIAL``: what a recorded trial holds, in words.

Frames and rate of the clock and of every sensor stream, the video size, the
actions in the order they ran with their durations (named when the task is
known: ``--task`` or the task named in task_info.json), and the labels. The
trial is read by the same loaders as everywhere else, so a malformed trial
fails here with the file and index at fault.
"""

from __future__ import annotations

import argparse

import numpy as np

from taskmon.errors import TaskModelError
from taskmon.task import TaskModel, load_task
from taskmon.tracking.durations import frame_period
from taskmon.trial.layouts import layout_of, load_trial
from taskmon.trial.trial import Trial


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("info", help="summarise a recorded trial",
                       description="Summarise a trial: frames and rates per stream, video size, actions in order "
                       "with durations, labels.")
    p.add_argument("trial", metavar="TRIAL", help="trial folder or file in any supported layout")
    p.add_argument("--task", default=None, help="task YAML or bundled task name, to name actions and outcomes")
    return p


def _rate(times: np.ndarray) -> str:
    if len(times) < 2:
        return "-"
    span = float(times[-1] - times[0])
    return f"{(len(times) - 1) / span:.1f} Hz" if span > 0 else "-"


def describe(trial: Trial, task: TaskModel | None = None) -> list[str]:
    """The summary as lines of text (also used by tests)."""
    lines = [f"trial {trial.name}" + (f" ({trial.path})" if trial.path else "")]
    if trial.task or trial.robot:
        lines.append(f"  task: {trial.task or '?'}  robot: {trial.robot or '?'}")
    lines.append(f"  clock: {trial.n_frames} frames at {_rate(trial.frame_times)} over {trial.duration:.2f} s")
    if trial.frames is not None:
        h, w = np.asarray(trial.frames[0]).shape[:2]
        lines.append(f"  video: {len(trial.frames)} frames of {w}x{h}")
    else:
        lines.append("  video: none")
    if trial.rendered_body is not None:
        lines.append(f"  rendered body: {len(trial.rendered_body)} images")
    if trial.camera_poses is not None:
        lines.append(f"  camera poses: {len(trial.camera_poses)}")
    for name, stream in trial.streams.items():
        width = stream.values.shape[1]
        names = f" [{', '.join(stream.names[:6])}{', ...' if len(stream.names) > 6 else ''}]" if stream.names else ""
        lines.append(f"  stream {name}: {len(stream)} readings x {width} at {_rate(stream.times)}{names}")
    segments = trial.action_segments()
    if segments:
        source = "predicted" if trial.actions_predicted else "recorded"
        lines.append(f"  actions ({source}, in order): {len(segments)} segments")
        for action_id, start, end in segments:
            name = ""
            if task is not None:
                action = task.action_by_id(action_id)
                name = f" {action.name}" if action else " (not in the task)"
            t0 = trial.frame_times[start]
            length = trial.frame_times[end] - t0 + frame_period(trial)  # as expected durations count it
            lines.append(f"    {action_id}{name}: frames {start}-{end}, {length:.2f} s "
                         f"(from {t0 - trial.frame_times[0]:.2f} s)")
    else:
        lines.append("  actions: none recorded")
    labels = trial.labels
    if labels.outcome is None and not labels.anomalies:
        lines.append("  labels: none")
    else:
        if labels.outcome is not None:
            outcome_name = labels.outcome_name
            if outcome_name is None and task is not None:
                outcome_name = task.outcome_names().get(labels.outcome)
            lines.append(f"  outcome: {labels.outcome}" + (f" ({outcome_name})" if outcome_name else ""))
        if labels.anomalies:
            ranges = ", ".join(f"{s}-{e}" for s, e in labels.anomalies)
            lines.append(f"  anomalous frames: {ranges} ({int(labels.frame_mask(trial.n_frames).sum())} frames)")
        for key, value in labels.extra.items():
            lines.append(f"  label {key}: {value}")
    return lines


def run(args: argparse.Namespace) -> int:
    trial = load_trial(args.trial)
    task = None
    if args.task:
        task = load_task(args.task)
    elif trial.task:
        try:
            task = load_task(trial.task)
        except TaskModelError:
            task = None  # a task the trial names but this installation does not have: ids stay unnamed
    layout = layout_of(args.trial)
    lines = describe(trial, task)
    if layout is not None:
        lines.insert(1, f"  layout: {layout.name}")
    print("\n".join(lines))
    return 0
