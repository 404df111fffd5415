"""``taskmon fit``: train and calibrate a task's detectors on a folder of trials.

Which trials each detector sees follows the dataset's ``split.json`` when
there is one (the simulator writes it): detectors that learn from nominal
executions get the nominal ``train`` trials, detectors that learn from
labelled failures get every ``train`` and ``val`` trial, and thresholds are
calibrated on the nominal ``val`` trials (the nominal training trials when
there is no ``val``). Without ``split.json`` all trials are used and their
labels decide. The fitted models land in a models dir
(:mod:`taskmon.monitor.models_dir`) that ``taskmon monitor`` reads.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from taskmon.detectors import discovery
from taskmon.detectors.contract import DEFAULT_TARGET_FPR, Detector
from taskmon.detectors.discovery import build_detectors, require_valid_configs
from taskmon.errors import PluginError, TaskmonError, TrialError
from taskmon.monitor.models_dir import prepare_models_dir, write_models
from taskmon.task import load_task
from taskmon.task.model import DetectorSpec, TaskModel
from taskmon.tracking.durations import expected_durations
from taskmon.trial.layouts import load_trials, read_split
from taskmon.trial.trial import Trial


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("fit", help="train and calibrate the task's detectors",
                       description="Fit the detectors a task configures on a folder of trials, calibrate their "
                                   "thresholds on nominal trials, and write a models dir for `taskmon monitor`.")
    p.add_argument("--task", required=True, help="task YAML file or bundled task name")
    p.add_argument("--trials", required=True, type=Path, metavar="DIR",
                   help="dataset folder (with split.json from `taskmon simulate`) or folder of trials")
    p.add_argument("--out", required=True, type=Path, metavar="MODELS_DIR", help="models dir to write")
    p.add_argument("--target-fpr", type=float, default=DEFAULT_TARGET_FPR,
                   help=f"false-positive rate on nominal frames the thresholds aim at (default {DEFAULT_TARGET_FPR:g})")
    p.add_argument("--detectors", default=None, metavar="A,B",
                   help="only these detectors (comma-separated instance names from the task YAML, or installed "
                        "detector plugins the YAML does not list, fitted with their default settings)")
    p.add_argument("--action-predictor", default=None, metavar="TYPE",
                   help="also train an action predictor (entry point in taskmon.action_predictors) for trials "
                        "recorded without an action timeline")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


@dataclass
class FitData:
    """The trials each role gets, chosen by split.json or by labels."""

    nominal_train: list[Trial]
    labelled_train: list[Trial]  # train + val, nominal and failures, for detectors that learn from failures
    calibration: list[Trial]
    notes: list[str] = field(default_factory=list)


def is_nominal(trial: Trial) -> bool:
    """Unlabelled trials count as nominal (recordings of normal operation)."""
    return trial.labels.is_nominal is not False


def select_trials(folder: Path) -> FitData:
    splits = read_split(folder)
    notes: list[str] = []
    if splits is not None:
        train = load_trials(folder, "train")
        val = load_trials(folder, "val") if splits.get("val") else []
    else:
        train, val = load_trials(folder), []
        notes.append("no split.json: every trial is used, labels decide what is nominal")
    unlabelled = [t.name for t in train + val if t.labels.is_nominal is None]
    if unlabelled:
        notes.append(f"{len(unlabelled)} trials have no labels and are taken as nominal")
    nominal_train = [t for t in train if is_nominal(t)]
    nominal_val = [t for t in val if is_nominal(t)]
    if not nominal_train:
        raise TrialError(f"{folder}: no nominal training trial to fit on"
                         + (" (split 'train' of split.json)" if splits is not None else ""))
    calibration = nominal_val or nominal_train
    if not nominal_val:
        notes.append("thresholds calibrated on the nominal training trials (no nominal val trials)")
    return FitData(nominal_train, train + val, calibration, notes)


class _Progress:
    """Adapts the detector's ``progress(done, total)`` callback to a tqdm bar."""

    def __init__(self, label: str, quiet: bool) -> None:
        from tqdm import tqdm

        self.bar = tqdm(desc=label, unit="step", disable=quiet, file=sys.stderr, leave=True)

    def __call__(self, done: int, total: int) -> None:
        if self.bar.total != total:
            self.bar.total = total
        self.bar.n = done
        self.bar.refresh()

    def close(self) -> None:
        self.bar.close()


def fit_detectors(task: TaskModel, detectors: Sequence[Detector], data: FitData, target_fpr: float,
                  quiet: bool = False) -> dict[str, Any]:
    """Fit and calibrate each detector; returns per-detector statistics for models.json."""
    stats: dict[str, Any] = {}
    for detector in detectors:
        trials = data.labelled_train if detector.learns_from_failures else data.nominal_train
        if not detector.learns_from_failures and len(trials) < detector.recommended_nominal_trials:
            print(f"warning: {detector.instance_name} learns from {len(trials)} nominal trials; "
                  f"{detector.recommended_nominal_trials} or more are recommended, fewer make it flag ordinary "
                  f"variation", file=sys.stderr)
        progress = _Progress(f"fit {detector.instance_name}", quiet)
        try:
            start = time.perf_counter()
            detector.fit(trials, progress=progress)
            fit_s = time.perf_counter() - start
            progress.bar.set_description(f"calibrate {detector.instance_name}")
            start = time.perf_counter()
            detector.calibrate(data.calibration, target_fpr=target_fpr)
            calibrate_s = time.perf_counter() - start
        except TaskmonError:
            raise
        except Exception as exc:  # noqa: BLE001 - name the plugin instead of a deep traceback
            raise PluginError(f"detector {detector.instance_name!r} ({detector.name}) failed while fitting: "
                              f"{type(exc).__name__}: {exc}") from exc
        finally:
            progress.close()
        detector.fitted = True
        stats[detector.instance_name] = {
            "type": detector.name, "version": detector.version, "trials": len(trials),
            "calibration_trials": len(data.calibration), "fit_s": round(fit_s, 3),
            "calibrate_s": round(calibrate_s, 3)}
    return stats


def with_installed_detectors(task: TaskModel, names: Sequence[str]) -> TaskModel:
    """The task, with each of ``names`` that it does not configure added as an installed plugin's defaults.

    ``--detectors motion_expectation`` on a task whose YAML does not list it
    should fit it rather than make the user copy the YAML first; a name that
    is neither configured nor installed is an error naming both lists.
    """
    configured = [s.instance_name for s in task.detectors]
    added = [n for n in names if n not in configured]
    if not added:
        return task
    installed = {d.name for d in discovery.installed_detectors() if d.detector_class is not None}
    unknown = [n for n in added if n not in installed]
    if unknown:
        raise PluginError(f"--detectors: {unknown[0]!r} is neither a detector of task {task.task!r} "
                          f"(configured: {', '.join(configured) or 'none'}) nor an installed detector plugin "
                          f"(installed: {', '.join(sorted(installed)) or 'none'})")
    for name in added:
        print(f"note: task {task.task!r} does not configure {name!r}; fitting it with the plugin's default "
              f"settings", file=sys.stderr)
    specs = [*task.detectors, *(DetectorSpec(type=n) for n in added)]
    return task.model_copy(update={"detectors": specs})


def run(args: argparse.Namespace) -> int:
    task = load_task(args.task)
    require_valid_configs(task)  # every config problem at its line, before any long work
    if not 0.0 <= args.target_fpr < 1.0:
        raise TaskmonError(f"--target-fpr must be in [0, 1), got {args.target_fpr}")
    only = [n.strip() for n in args.detectors.split(",") if n.strip()] if args.detectors else None
    if only:
        task = with_installed_detectors(task, only)
    configured = [s.instance_name for s in task.detectors]
    if not configured:
        raise PluginError(f"task {task.task!r} configures no detectors (add a 'detectors:' list to its YAML)")
    out = prepare_models_dir(args.out)
    detectors = build_detectors(task, only=only)
    data = select_trials(args.trials)
    for note in data.notes:
        print(f"note: {note}", file=sys.stderr)

    predictor_entry = None
    seen = {id(t) for t in data.labelled_train}
    everything = data.labelled_train + [t for t in data.calibration if id(t) not in seen]
    if args.action_predictor:
        from taskmon.tracking.predictor import (
            fill_missing_timeline,
            fit_action_predictor,
            load_action_predictor,
        )

        predictor_entry = fit_action_predictor(task, everything, args.action_predictor, out / "action_predictor")
        predictor = load_action_predictor(out, predictor_entry, task)
        filled = sum(fill_missing_timeline(t, predictor) for t in everything)
        if filled:
            print(f"note: action timelines predicted for {filled} trials", file=sys.stderr)
    missing = [t.name for t in everything if t.actions is None]
    if missing:
        print(f"note: {len(missing)} trials have no action timeline (e.g. {missing[0]}); pass "
              f"--action-predictor to learn one", file=sys.stderr)

    started = time.perf_counter()
    stats = fit_detectors(task, detectors, data, args.target_fpr, quiet=args.quiet)
    fit = {
        "trials_dir": str(args.trials),
        "nominal_train_trials": len(data.nominal_train),
        "labelled_train_trials": len(data.labelled_train),
        "calibration_trials": len(data.calibration),
        "target_fpr": args.target_fpr,
        "seconds": {name: s["fit_s"] for name, s in stats.items()},
        "detectors": stats,
        "expected_durations_s": {str(k): v for k, v in expected_durations(task, data.nominal_train).items()},
        "total_s": round(time.perf_counter() - started, 3),
    }
    path = write_models(out, task, detectors, fit=fit, action_predictor=predictor_entry)
    print(f"fitted {len(detectors)} detector{'s' if len(detectors) != 1 else ''} for task {task.task} on "
          f"{len(data.nominal_train)} nominal trials ({len(data.calibration)} for calibration): {path}")
    for name, s in stats.items():
        print(f"  {name:<24} {s['type']:<20} fit {s['fit_s']:8.2f} s  calibrate {s['calibrate_s']:8.2f} s")
    return 0
