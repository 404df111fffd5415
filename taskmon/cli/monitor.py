"""``taskmon monitor``: replay trials through the fitted detectors and write failure reports.

For every trial: ``OUT/<trial>/report.json`` (the versioned report), then
``report.html`` and an annotated video when the renderers
(:mod:`taskmon.report.html`, :mod:`taskmon.report.video`) are installed,
and ``OUT/index.html`` when several trials were monitored. A renderer that
fails is reported and does not lose the JSON report.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from taskmon.detectors.discovery import require_valid_configs
from taskmon.errors import TaskmonError
from taskmon.monitor.models_dir import Models, load_models
from taskmon.monitor.monitor import DEFAULT_MAX_DETECTOR_MS, DEFAULT_STALE_AFTER_S
from taskmon.monitor.offline import monitor_trial
from taskmon.report.model import Artifact, Report
from taskmon.task import load_task
from taskmon.task.model import TaskModel
from taskmon.trial.layouts import find_trials, layout_of, load_trial
from taskmon.trial.trial import Trial

REPORT_FILE = "report.json"
VIDEO_FILE = "annotated.mp4"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("monitor", help="monitor recorded trials and write failure reports",
                       description="Replay trials through the fitted detectors and write, per trial, "
                                   "OUT/<trial>/report.json, report.html and an annotated video.")
    p.add_argument("--task", required=True, help="task YAML file or bundled task name")
    p.add_argument("--trial", required=True, action="append", type=Path, metavar="DIR", dest="trials",
                   help="a trial folder, or a dataset folder (all its trials); repeat for several")
    p.add_argument("--models", required=True, type=Path, metavar="MODELS_DIR", help="written by `taskmon fit`")
    p.add_argument("--out", required=True, type=Path, metavar="OUT", help="folder for the reports")
    p.add_argument("--split", default=None, help="with a dataset folder: only this split of its split.json")
    p.add_argument("--detectors", default=None, metavar="A,B", help="only these fitted detectors")
    p.add_argument("--max-detector-ms", type=float, default=DEFAULT_MAX_DETECTOR_MS,
                   help="per-frame time budget of a detector; over it on 10 consecutive frames it is "
                        f"isolated (0: no budget; default {DEFAULT_MAX_DETECTOR_MS:g})")
    p.add_argument("--stale-after", type=float, default=DEFAULT_STALE_AFTER_S, metavar="SECONDS",
                   help=f"a sensor reading older than this makes the frame stale (default {DEFAULT_STALE_AFTER_S:g})")
    p.add_argument("--no-html", action="store_true", help="do not write report.html")
    p.add_argument("--no-video", action="store_true", help="do not write the annotated video")
    return p


@dataclass
class Monitored:
    trial: Trial
    report: Report
    folder: Path


def trial_paths(paths: Sequence[Path], split: str | None = None) -> list[Path]:
    """Expand dataset folders into their trials, keeping the order given."""
    found: list[Path] = []
    for path in paths:
        if not path.exists():
            raise TaskmonError(f"{path}: no such trial or dataset folder")
        found.extend([path] if layout_of(path) is not None else find_trials(path, split))
    return list(dict.fromkeys(found))


def _renderer(module: str, function: str) -> Any | None:
    """A renderer function when its module is installed, else None."""
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name == module:
            return None
        raise
    return getattr(mod, function, None)


def render(report: Report, trial: Trial, folder: Path, html: bool = True, video: bool = True) -> list[str]:
    """Write report.html and the annotated video next to report.json; returns problems met."""
    problems: list[str] = []
    if video and trial.has_video:
        write_video = _renderer("taskmon.report.video", "write_annotated_video")
        if write_video is not None:
            try:
                write_video(report, trial, folder / VIDEO_FILE)
                report.artifacts = [a for a in report.artifacts if a.path != VIDEO_FILE]
                report.artifacts.append(Artifact(kind="video", path=VIDEO_FILE,
                                                 caption="annotated video (action, scores, verdict per frame)"))
            except Exception as exc:  # noqa: BLE001 - keep the JSON report whatever the renderer does
                problems.append(f"{trial.name}: annotated video failed: {type(exc).__name__}: {exc}")
    if html:
        write_html = _renderer("taskmon.report.html", "write_html")
        if write_html is not None:
            try:
                write_html(report, trial, folder)
            except Exception as exc:  # noqa: BLE001
                problems.append(f"{trial.name}: HTML report failed: {type(exc).__name__}: {exc}")
    return problems


def write_report(report: Report, folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / REPORT_FILE
    path.write_text(report.model_dump_json(indent=1), encoding="utf-8")
    return path


def monitor_trials(task: TaskModel, models: Models, paths: Sequence[Path], out: Path, *,
                   html: bool = True, video: bool = True, **monitor_options: Any) -> tuple[list[Monitored], list[str]]:
    """Monitor each trial, write its report and renderings; returns what was monitored and problems met."""
    done: list[Monitored] = []
    problems: list[str] = []
    used: set[str] = set()
    for path in paths:
        trial = load_trial(path)
        if trial.actions is None and models.action_predictor is not None:
            from taskmon.tracking.predictor import fill_missing_timeline

            fill_missing_timeline(trial, models.action_predictor)
        name = trial.name
        suffix = 2
        while name in used:
            name, suffix = f"{trial.name}_{suffix}", suffix + 1
        used.add(name)
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        report = monitor_trial(task, models.detectors, trial, expected_durations=models.expected_durations,
                               artifacts_dir=folder, **monitor_options)
        write_report(report, folder)
        problems.extend(render(report, trial, folder, html=html, video=video))
        write_report(report, folder)  # again: renderers may have added artifacts
        done.append(Monitored(trial, report, folder))
    if len(done) > 1 and html:
        write_index = _renderer("taskmon.report.html", "write_index")
        if write_index is not None:
            try:
                write_index([(m.report, f"{m.folder.name}/report.html") for m in done], out)
            except Exception as exc:  # noqa: BLE001
                problems.append(f"index page failed: {type(exc).__name__}: {exc}")
    return done, problems


def _ground_truth(report: Report) -> str:
    truth = report.ground_truth
    if truth is None or truth.outcome is None:
        return "-"
    return truth.outcome_name or str(truth.outcome)


def print_table(done: Sequence[Monitored], out: Path) -> None:
    rows = [("trial", "verdict", "action", "onset", "truth")]
    for m in done:
        r = m.report
        rows.append((m.folder.name, r.verdict, r.failed_action or "-",
                     "-" if r.onset is None else f"{r.onset:.2f} s", _ground_truth(r)))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    for row in rows:
        print("  " + "  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip())
    health = [f"{m.folder.name}: degraded {', '.join(m.report.health.degraded)}" for m in done
              if m.report.health.degraded]
    for line in health:
        print(f"  note: {line}")
    index = out / "index.html"
    where = index if index.exists() else out
    print(f"reports in {where}")


def run(args: argparse.Namespace) -> int:
    task = load_task(args.task)
    require_valid_configs(task)  # every config problem at its line, before any long work
    only = [n.strip() for n in args.detectors.split(",") if n.strip()] if args.detectors else None
    models = load_models(args.models, task, only=only)
    if not models.detectors:
        raise TaskmonError(f"{args.models}: no fitted detectors to run")
    paths = trial_paths(args.trials, args.split)
    done, problems = monitor_trials(task, models, paths, args.out, html=not args.no_html,
                                    video=not args.no_video, max_detector_ms=args.max_detector_ms or None,
                                    stale_after_s=args.stale_after)
    print_table(done, args.out)
    for problem in problems:
        print(f"warning: {problem}", file=sys.stderr)
    return 1 if problems else 0
