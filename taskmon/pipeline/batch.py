"""Batch monitoring: replay recorded trials through the fitted detectors and write their failure reports.

For every trial: ``OUT/<trial>/report.json`` (the versioned report), then
``report.html`` and an annotated video when the renderers
(:mod:`taskmon.report.html`, :mod:`taskmon.report.video`) are installed,
and ``OUT/index.html`` when several trials were monitored. A renderer that
fails is reported and does not lose the JSON report::

    from taskmon.pipeline.batch import monitor_trials, trial_paths
    from taskmon.pipeline.models import load_models
    from taskmon.task import load_task

    task = load_task("bookshelf_place")
    batch = monitor_trials(task, load_models("models", task), trial_paths(["data"], "test"), "reports")
    for monitored in batch.done:
        print(monitored.trial.name, monitored.report.verdict)
    for problem in batch.failed:  # trials that failed to load or monitor: skipped, the others went on
        print(problem.line())

A trial that fails to load, monitor or write is reported and skipped
(:mod:`taskmon.pipeline.problems`); ``fail_fast=True`` raises instead.
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
import shutil
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from taskmon.atomic import output_lock, write_text, write_with
from taskmon.errors import TaskmonError
from taskmon.monitor.offline import monitor_trial
from taskmon.pipeline.models import Models
from taskmon.pipeline.problems import TrialProblem, attempt
from taskmon.report.model import Artifact, Report, load_report
from taskmon.task.model import TaskModel
from taskmon.trial.layouts import find_trials, layout_of, load_trial
from taskmon.trial.trial import Trial

REPORT_FILE = "report.json"
#: The annotated video beside report.json, in a format browsers play inside report.html: H.264 with PyAV
#: (the ``report`` extra), VP8 WebM through OpenCV without it.
VIDEO_FILE = "annotated.mp4" if importlib.util.find_spec("av") is not None else "annotated.webm"

log = logging.getLogger(__name__)


@dataclass
class Monitored:
    """One monitored trial: the trial, its report and the folder the report is in."""

    trial: Trial
    report: Report
    folder: Path


@dataclass
class BatchResult:
    """What a batch run did: the trials monitored, problems met (renderers), the trials that failed."""

    done: list[Monitored] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    failed: list[TrialProblem] = field(default_factory=list)


def trial_paths(paths: Sequence[str | Path], split: str | None = None) -> list[Path]:
    """Expand dataset folders into their trials, keeping the order given."""
    found: list[Path] = []
    for path in map(Path, paths):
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


def render(report: Report, trial: Trial | None, folder: Path, html: bool = True, video: bool = True,
           base_dir: Path | None = None) -> list[str]:
    """Write report.html and the annotated video next to report.json; returns problems met.

    ``base_dir``: where the report's relative artifact paths are (default ``folder``); without a trial
    only the HTML is written (no frames: no video, no key frames).
    """
    problems: list[str] = []
    if video and trial is not None and trial.has_video:
        write_video = _renderer("taskmon.report.video", "write_annotated_video")
        if write_video is not None:
            try:
                write_video(report, trial, folder / VIDEO_FILE)
                report.artifacts = [a for a in report.artifacts
                                    if a.path not in (VIDEO_FILE, "annotated.mp4", "annotated.webm")]
                report.artifacts.append(Artifact(kind="video", path=VIDEO_FILE,
                                                 caption="annotated video (action, scores, verdict per frame)"))
            except Exception as exc:  # noqa: BLE001 - keep the JSON report whatever the renderer does
                problems.append(f"{trial.name}: annotated video failed: {type(exc).__name__}: {exc}")
    if html:
        write_html = _renderer("taskmon.report.html", "write_html")
        if write_html is not None:
            try:
                write_html(report, trial, folder, base_dir=base_dir)
            except Exception as exc:  # noqa: BLE001
                problems.append(f"{report.trial}: HTML report failed: {type(exc).__name__}: {exc}")
    return problems


def rerender(report_path: str | Path, out: str | Path, trial_path: str | Path | None = None, *,
             html: bool = True, video: bool = True) -> tuple[Report, list[str]]:
    """Render a saved report again (from the live node, another machine, an older taskmon) into ``out``.

    With ``trial_path`` (the recording it was made from) the annotated video and the key frames are
    made from its frames; without it the page is rendered from the report alone and a video already
    beside the report is copied along. ``out/report.json`` is written too. Returns the report and the
    problems met (a trial that does not match the report, a renderer that failed).
    """
    source = Path(report_path)
    report = load_report(source)
    source_dir = source if source.is_dir() else source.parent
    out = Path(out)
    problems: list[str] = []
    trial = load_trial(trial_path) if trial_path is not None else None
    if trial is not None:
        if trial.name != report.trial:
            problems.append(f"{trial_path}: trial {trial.name!r} is not the report's trial {report.trial!r}; "
                            "rendered anyway")
        if report.health.frames and trial.n_frames != report.health.frames:
            problems.append(f"{trial_path}: {trial.n_frames} frames, the report monitored {report.health.frames}; "
                            "frame numbers may not match")
    out.mkdir(parents=True, exist_ok=True)
    with output_lock(out, "taskmon report"):
        same = out.resolve() == source_dir.resolve()
        if trial is None and video and not same:
            for artifact in [a for a in report.artifacts if a.kind == "video"]:
                src = source_dir / artifact.path
                if src.is_file() and not Path(artifact.path).is_absolute():
                    target = out / artifact.path
                    target.parent.mkdir(parents=True, exist_ok=True)
                    write_with(target, lambda tmp, src=src: shutil.copyfile(src, tmp))
        problems.extend(render(report, trial, out, html=html, video=video, base_dir=source_dir))
        write_report(report, out)
    return report, problems


def write_report(report: Report, folder: Path) -> Path:
    """Write ``folder/report.json`` atomically; returns its path."""
    return write_text(Path(folder) / REPORT_FILE, report.model_dump_json(indent=1))


def monitor_trials(task: TaskModel, models: Models, paths: Sequence[str | Path], out: str | Path, *,
                   html: bool = True, video: bool = True, fail_fast: bool = False, engine: Any = None,
                   **monitor_options: Any) -> BatchResult:
    """Monitor each trial, write its report and renderings; a trial that fails is reported and skipped.

    ``engine`` (:class:`taskmon.pipeline.engine.Engine`): where the trials
    are monitored (default: one after the other in this process); the
    reports are the same.
    """
    out = Path(out)
    with output_lock(out, "taskmon monitor"):
        return _monitor_all(task, models, paths, out, html, video, fail_fast, monitor_options, engine)


@dataclass(frozen=True)
class _MonitorJob:
    task: TaskModel
    models: Models
    html: bool
    video: bool
    monitor_options: dict[str, Any]


def _monitor_in_worker(job: _MonitorJob, item: tuple[Path, Path]) -> tuple[Report, list[str]]:
    from taskmon.pipeline.engine import stage

    path, folder = item
    trial = stage("load", lambda: load_trial(path))
    problems: list[str] = []
    done = stage("monitor", lambda: _monitor_one(job.task, job.models, trial, folder, job.html, job.video, problems,
                                                 job.monitor_options))
    return done.report, problems


def _monitor_all(task: TaskModel, models: Models, paths: Sequence[str | Path], out: Path, html: bool, video: bool,
                 fail_fast: bool, monitor_options: dict[str, Any], engine: Any = None) -> BatchResult:
    from taskmon.pipeline.engine import run_trials, trial_size

    result = BatchResult()
    used: set[str] = set()
    parallel = engine is not None and (engine.kind == "ray" or engine.local_workers > 1) and len(paths) > 1
    queued: list[tuple[Path, Path]] = []
    loaded: dict[Path, Trial] = {}
    for path in paths:
        trial = attempt(path, "load", lambda path=path: load_trial(path), result.failed, fail_fast)
        if trial is None:
            continue
        name = trial.name
        suffix = 2
        while name in used:
            name, suffix = f"{trial.name}_{suffix}", suffix + 1
        used.add(name)
        folder = out / name
        if parallel:  # the workers load and monitor; this process keeps the trial for the result
            queued.append((Path(path), folder))
            loaded[folder] = trial
            continue
        done = attempt(path, "monitor", lambda trial=trial, folder=folder: _monitor_one(
            task, models, trial, folder, html, video, result.problems, monitor_options), result.failed, fail_fast)
        if done is not None:
            result.done.append(done)
    if queued:
        job = _MonitorJob(task, models, html, video, dict(monitor_options))
        finished: dict[int, Monitored] = {}
        failed: dict[int, TrialProblem] = {}
        for outcome in run_trials(_monitor_in_worker, job, queued, engine=engine, fail_fast=fail_fast,
                                  name_of=lambda item: str(item[0]), cost_of=trial_size):
            if outcome.problem is not None:
                failed[outcome.index] = outcome.problem
                continue
            report, problems = outcome.result
            folder = outcome.item[1]
            result.problems.extend(problems)
            finished[outcome.index] = Monitored(loaded[folder], report, folder)
        result.done.extend(finished[i] for i in sorted(finished))
        result.failed.extend(failed[i] for i in sorted(failed))
    if (len(result.done) > 1 or result.failed) and html:
        write_index = _renderer("taskmon.report.html", "write_index")
        if write_index is not None:
            try:
                write_index([(m.report, f"{m.folder.name}/report.html") for m in result.done], out,
                            failed=[(Path(p.trial).name, p.line()) for p in result.failed])
            except Exception as exc:  # noqa: BLE001
                result.problems.append(f"index page failed: {type(exc).__name__}: {exc}")
    return result


def _monitor_one(task: TaskModel, models: Models, trial: Trial, folder: Path, html: bool, video: bool,
                 problems: list[str], monitor_options: dict[str, Any]) -> Monitored:
    if trial.actions is None and models.action_predictor is not None:
        from taskmon.tracking.predictor import fill_missing_timeline

        fill_missing_timeline(trial, models.action_predictor)
    folder.mkdir(parents=True, exist_ok=True)
    log.debug("monitoring %s into %s", trial.name, folder)
    report = monitor_trial(task, models.detectors, trial, expected_durations=models.expected_durations,
                           identification=models.identification,
                           artifacts_dir=folder, **monitor_options)
    write_report(report, folder)
    problems.extend(render(report, trial, folder, html=html, video=video))
    write_report(report, folder)  # again: renderers may have added artifacts
    log.debug("%s: verdict %s", trial.name, report.verdict)
    return Monitored(trial, report, folder)


def _ground_truth(report: Report) -> str:
    truth = report.ground_truth
    if truth is None or truth.outcome is None:
        return "-"
    return truth.outcome_name or str(truth.outcome)


def table_lines(done: Sequence[Monitored], out: str | Path, failed: Sequence[TrialProblem] = ()) -> list[str]:
    """The lines of the table ``taskmon monitor`` and ``taskmon demo`` print: verdict against ground truth
    per trial (a trial that failed to load or monitor as ``FAILED (stage)``), degraded health notes, and
    where the reports are."""
    rows = [("trial", "verdict", "action", "onset", "truth")]
    for m in done:
        r = m.report
        rows.append((m.folder.name, r.verdict, r.failed_action or "-",
                     "-" if r.onset is None else f"{r.onset:.2f} s", _ground_truth(r)))
    for problem in failed:
        rows.append((Path(problem.trial).name, f"FAILED ({problem.stage})", "-", "-", "-"))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = ["  " + "  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows]
    lines += [f"  note: {m.folder.name}: degraded {', '.join(m.report.health.degraded)}" for m in done
              if m.report.health.degraded]
    index = Path(out) / "index.html"
    lines.append(f"reports in {index if index.exists() else out}")
    return lines
