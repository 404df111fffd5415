"""``taskmon eval``: how well the fitted detectors find the labelled failures of a set of trials.

Argument parsing and printing only; the pipeline is
:func:`taskmon.pipeline.evaluate.evaluate_task` (frame-level AUC-ROC and
AUC-PR, trial-level precision / recall / F1 / FPR and detection delay per
detector and for the fused score; writes ``OUT/metrics.json``,
``OUT/scores.npz`` and ROC / PR curves as SVG).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from taskmon.cli.options import add_batch_options, cache_of, engine_of
from taskmon.detectors.discovery import require_valid_configs
from taskmon.pipeline.evaluate import FUSED, evaluate_task
from taskmon.pipeline.problems import EXIT_TRIALS_FAILED, summary_line
from taskmon.task import load_task


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("eval", help="evaluate fitted detectors on labelled trials",
                       description="Monitor labelled trials with fitted models and compute frame-level AUC-ROC / "
                                   "AUC-PR, trial-level precision / recall / F1 / FPR and detection delay per "
                                   "detector and for the fused score.")
    p.add_argument("--task", required=True, help="task YAML file or bundled task name")
    p.add_argument("--trials", required=True, type=Path, help="dataset folder (or one trial folder)")
    p.add_argument("--models", required=True, type=Path, help="models folder written by taskmon fit")
    p.add_argument("--out", required=True, type=Path, help="output folder (metrics.json, curves)")
    p.add_argument("--split", default=None,
                   help="split of split.json to evaluate (default: test when the dataset has split.json)")
    p.add_argument("--detectors", nargs="*", default=None, help="only these fitted detectors")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--fail-fast", action="store_true",
                   help="stop at the first trial that fails to load or monitor (default: report it, skip it, compute "
                        f"the metrics on the others, and exit with code {EXIT_TRIALS_FAILED})")
    p.add_argument("--resume", action="store_true",
                   help="keep the per-trial scores an interrupted eval of the same models and trials left in "
                        "OUT/trials and evaluate only the others")
    add_batch_options(p)
    return p


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return "   -  " if math.isnan(value) else f"{value:6.3f}"
    return f"{value:6d}" if isinstance(value, int) else str(value)


def print_table(metrics: dict[str, dict[str, Any]]) -> None:
    cols = [("frame_auc_roc", "AUC-ROC"), ("frame_auc_pr", "AUC-PR"), ("precision", "prec"),
            ("recall", "recall"), ("f1", "F1"), ("fpr", "FPR"), ("detection_delay_median_s", "delay s")]
    width = max(len(k) for k in metrics) + 2
    print("detector".ljust(width) + " ".join(c[1].rjust(7) for c in cols))
    for name, entry in metrics.items():
        print(name.ljust(width) + " ".join(_fmt(entry.get(c[0], float("nan"))).rjust(7) for c in cols))


def print_failure_modes(metrics: dict[str, dict[str, Any]]) -> None:
    """Frame AUC-ROC per failure mode and detector (modes as columns)."""
    modes = sorted({m for entry in metrics.values() for m in entry.get("per_failure_mode", {})})
    if not modes:
        return
    width = max(len(k) for k in metrics) + 2
    cols = [max(len(m), 7) for m in modes]
    print("frame AUC-ROC per failure mode")
    print("detector".ljust(width) + " ".join(m.rjust(c) for m, c in zip(modes, cols)))
    for name, entry in metrics.items():
        per = entry.get("per_failure_mode", {})
        print(name.ljust(width) + " ".join(_fmt(per.get(m, {}).get("frame_auc_roc", float("nan"))).rjust(c)
                                           for m, c in zip(modes, cols)))


def print_identification(metrics: dict[str, dict[str, Any]]) -> None:
    """Which failure mode the report named against the labelled one (detected failed trials), per identifier."""
    fused = metrics.get(FUSED, {})
    for which, found in fused.get("identification", {}).items():
        if not found or not found.get("detected_failed_trials"):
            continue
        print(f"failure mode named right ({which} identifier) in {found['named_right']}/"
              f"{found['detected_failed_trials']} detected failed trials ({found['accuracy']:.0%})")
        confusion = found["confusion"]
        named = sorted({n for row in confusion.values() for n in row})
        width = max([len("labelled \\ named"), *(len(m) for m in confusion)]) + 2
        cols = [max(len(n), 4) for n in named]
        print("labelled \\ named".ljust(width) + " ".join(n.rjust(c) for n, c in zip(named, cols)))
        for mode, row in confusion.items():
            print(mode.ljust(width) + " ".join(str(row.get(n, 0)).rjust(c) for n, c in zip(named, cols)))
    confidence = fused.get("confidence")
    if confidence and confidence.get("trials"):
        kind = "calibrated" if confidence.get("calibrated") else "raw (not calibrated)"
        print(f"confidence ({kind}): mean {_fmt(confidence['mean_confidence'])}, "
              f"{confidence['right']}/{confidence['trials']} verdicts right, expected calibration error "
              f"{_fmt(confidence['expected_calibration_error'])}")


def run(args: argparse.Namespace) -> int:
    task = load_task(args.task)
    require_valid_configs(task)  # every config problem at its line, before any long work
    evaluation = evaluate_task(task, args.trials, args.models, args.out, split=args.split,
                               detectors=args.detectors, progress=not args.quiet, fail_fast=args.fail_fast,
                               engine=engine_of(args), resume=args.resume, cache=cache_of(args))
    print_table(evaluation.metrics)
    print_failure_modes(evaluation.metrics)
    print_identification(evaluation.metrics)
    print(f"wrote {evaluation.metrics_path} ({evaluation.n_trials} trials, split {evaluation.split or 'all'})")
    if evaluation.failed:
        print(summary_line(evaluation.failed, evaluation.n_trials + len(evaluation.failed)))
        return EXIT_TRIALS_FAILED
    return 0
