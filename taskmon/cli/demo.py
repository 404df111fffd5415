"""``taskmon demo``: simulate, fit, monitor and report in one command.

Simulates a bundled task (nominal trials to learn from, a test set with
injected failures), fits the task's detectors, monitors the test trials,
writes the reports (JSON, HTML, annotated video, an index page) and prints
a table of verdict against the simulator's ground truth. Sizes are small so
the whole run takes a minute or two on a laptop's two cores.
"""

from __future__ import annotations

import argparse
import logging
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from taskmon.detectors.contract import DEFAULT_TARGET_FPR, Detector
from taskmon.detectors.discovery import build_detectors, require_valid_configs
from taskmon.errors import PluginError, TaskmonError
from taskmon.pipeline.batch import monitor_trials, table_lines
from taskmon.pipeline.evaluate import observable_modes
from taskmon.pipeline.fit import fit_task, select_trials
from taskmon.pipeline.models import MODELS_FILE, load_models, prepare_models_dir

log = logging.getLogger(__name__)

DEFAULT_TASK = "bookshelf_place"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("demo", help="simulate a task, fit, monitor and write reports in one go",
                       description="Simulate a bundled task (nominal training trials, test trials with "
                                   "failures), fit its detectors, monitor the test trials and write the reports.")
    p.add_argument("--out", type=Path, default=Path("taskmon_demo"), metavar="DIR",
                   help="folder for the data, models and reports (default ./taskmon_demo)")
    p.add_argument("--task", default=DEFAULT_TASK,
                   help=f"bundled task with a simulator scenario (default {DEFAULT_TASK})")
    p.add_argument("--trials", type=int, default=40,
                   help="trials to simulate (default 40, half with failures; 12 nominal ones train)")
    p.add_argument("--seed", type=int, default=1, help="seed of the simulated dataset (default 1)")
    p.add_argument("--size", default="160x120", metavar="WxH", help="image size of the simulated camera")
    p.add_argument("--no-video", action="store_true", help="skip the annotated videos (faster)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def enough_data(detectors: Sequence[Detector], nominal_trials: int) -> tuple[list[Detector], list[Detector]]:
    """(detectors to fit, detectors left out) for a demo with this many nominal training trials.

    The demo is sized to take a minute; a detector whose statistics need
    more executions than that would only show false alarms, so it is left
    out with a note rather than spoiling the demo's verdicts.
    """
    keep = [d for d in detectors if d.learns_from_failures or nominal_trials >= d.recommended_nominal_trials]
    return keep, [d for d in detectors if d not in keep]


def _trials_for(nominal_train: int) -> int:
    """Trials to simulate so that the simulator's split gives this many nominal training trials."""
    from taskmon.simulator.dataset import DEFAULT_FAILURE_RATE, TRAIN_SHARE

    return int(np.ceil(nominal_train / (TRAIN_SHARE * (1.0 - DEFAULT_FAILURE_RATE))))


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise TaskmonError(f"--size must look like 160x120, got {text!r}") from None
    return w, h


def _step(message: str) -> None:
    print(f"==> {message}", flush=True)


def run(args: argparse.Namespace) -> int:
    from taskmon.task import load_task
    from taskmon.trial.layouts import find_trials

    try:
        from taskmon.simulator import simulate_dataset
    except ModuleNotFoundError as exc:  # pragma: no cover - the simulator ships with taskmon
        raise PluginError(f"the simulator is not available: {exc}") from None
    started = time.perf_counter()
    task = load_task(args.task)
    require_valid_configs(task)  # every config problem at its line, before any long work
    if not task.detectors:
        raise PluginError(f"task {task.task!r} configures no detectors; the demo has nothing to fit")
    out: Path = args.out
    data, models_dir, reports = out / "data", out / "models", out / "reports"
    if (models_dir / MODELS_FILE).exists() or (data / "split.json").exists():
        raise TaskmonError(f"{out}: holds an earlier demo; remove it or pass another --out")
    prepare_models_dir(models_dir)

    _step(f"simulating {args.trials} trials of {task.task} into {data}")
    summary = simulate_dataset(task, args.trials, args.seed, data, size=_size(args.size), progress=not args.quiet)
    outcomes = ", ".join(f"{k} {v}" for k, v in sorted(summary["outcomes"].items()))
    print(f"    {summary['frames']} frames; outcomes: {outcomes}; split: {summary['split']}")

    fit_data = select_trials(data)
    detectors, left_out = enough_data(build_detectors(task), len(fit_data.nominal_train))
    for detector in left_out:
        needed = _trials_for(detector.recommended_nominal_trials)
        print(f"    leaving out {detector.instance_name}: it wants {detector.recommended_nominal_trials} nominal "
              f"training trials, this demo has {len(fit_data.nominal_train)} (pass --trials {needed} to include it)")
    if not detectors:
        raise PluginError(f"every detector of task {task.task!r} wants more nominal trials than "
                          f"{len(fit_data.nominal_train)}; pass a larger --trials")
    _step(f"fitting {', '.join(d.instance_name for d in detectors)}")
    fit_task(task, data, models_dir, detectors=detectors, target_fpr=DEFAULT_TARGET_FPR, progress=not args.quiet,
             data=fit_data)
    models = load_models(models_dir, task)  # what `taskmon monitor` would load

    test = find_trials(data, "test")
    _step(f"monitoring {len(test)} test trials into {reports}")
    batch = monitor_trials(task, models, test, reports, html=True, video=not args.no_video)
    done, problems = batch.done, batch.problems + [p.line() for p in batch.failed]
    print("\n".join(table_lines(done, reports, batch.failed)))
    known = [m for m in done if m.report.ground_truth is not None and m.report.ground_truth.outcome is not None]
    agree = [m for m in known if m.report.verdict == (m.report.ground_truth.outcome_name or "")]
    seen = observable_modes(task, detectors) | {"nominal"}
    visible = [m for m in known if (m.report.ground_truth.outcome_name or "") in seen]
    print(f"verdict matches the simulator's ground truth in {len(agree)}/{len(known)} test trials; "
          f"{sum(m in agree for m in visible)}/{len(visible)} of those whose failure the configured detectors "
          f"can see ({', '.join(sorted(seen - {'nominal'})) or 'none'}) "
          f"({time.perf_counter() - started:.0f} s in all)")
    print(f"open {reports / 'index.html'} in a browser; per-trial JSON in {reports}/<trial>/report.json")
    for problem in problems:
        log.warning(problem)
    return 1 if problems else 0
