"""``taskmon monitor``: replay trials through the fitted detectors and write failure reports.

Argument parsing and printing only; the pipeline is
:func:`taskmon.pipeline.batch.monitor_trials` (per trial
``OUT/<trial>/report.json``, ``report.html``, an annotated video, and
``OUT/index.html`` for several trials). Renderer problems are logged as
warnings after the table, and the command then exits 1.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from taskmon.cli.options import add_batch_options, engine_of
from taskmon.detectors.discovery import require_valid_configs
from taskmon.errors import TaskmonError
from taskmon.monitor.monitor import DEFAULT_MAX_DETECTOR_MS, DEFAULT_STALE_AFTER_S
from taskmon.pipeline.batch import monitor_trials, table_lines, trial_paths
from taskmon.pipeline.models import load_models
from taskmon.pipeline.problems import EXIT_TRIALS_FAILED, summary_line
from taskmon.task import load_task

log = logging.getLogger(__name__)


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
    p.add_argument("--fail-fast", action="store_true",
                   help="stop at the first trial that fails to load or monitor (default: report it, skip it, go on, "
                        f"and exit with code {EXIT_TRIALS_FAILED})")
    add_batch_options(p, cache=False)
    return p


def run(args: argparse.Namespace) -> int:
    task = load_task(args.task)
    require_valid_configs(task)  # every config problem at its line, before any long work
    only = [n.strip() for n in args.detectors.split(",") if n.strip()] if args.detectors else None
    models = load_models(args.models, task, only=only)
    if not models.detectors:
        raise TaskmonError(f"{args.models}: no fitted detectors to run")
    paths = trial_paths(args.trials, args.split)
    batch = monitor_trials(task, models, paths, args.out, html=not args.no_html, video=not args.no_video,
                           fail_fast=args.fail_fast, engine=engine_of(args), max_detector_ms=args.max_detector_ms or None,
                           stale_after_s=args.stale_after)
    print("\n".join(table_lines(batch.done, args.out, batch.failed)))
    for problem in batch.problems:
        log.warning(problem)
    if batch.failed:
        print(summary_line(batch.failed, len(paths)))
        return EXIT_TRIALS_FAILED
    return 1 if batch.problems else 0
