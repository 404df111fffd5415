"""``taskmon fit``: train and calibrate a task's detectors on a folder of trials.

Argument parsing and printing only; the pipeline is
:func:`taskmon.pipeline.fit.fit_task` (which trials each detector sees, the
learned action durations, the models folder of :mod:`taskmon.pipeline.models`
that ``taskmon monitor`` reads).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from taskmon.cli.options import add_batch_options, cache_of, engine_of
from taskmon.detectors.contract import DEFAULT_TARGET_FPR
from taskmon.detectors.discovery import require_valid_configs
from taskmon.errors import TaskmonError
from taskmon.pipeline.fit import detectors_for, fit_task
from taskmon.pipeline.problems import EXIT_TRIALS_FAILED, summary_line
from taskmon.task import load_task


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
    p.add_argument("--target-trial-fpr", type=float, default=None, metavar="RATE",
                   help="trial-level calibration: at most this share of nominal calibration trials may raise an "
                        "alarm anywhere, for every detector and the fused alarm (overrides the YAML's "
                        "target_trial_fpr; default: as the YAML says, else the frame-quantile mode of --target-fpr)")
    p.add_argument("--detectors", default=None, metavar="A,B",
                   help="only these detectors (comma-separated instance names from the task YAML, or installed "
                        "detector plugins the YAML does not list, fitted with their default settings)")
    p.add_argument("--action-predictor", default=None, metavar="TYPE",
                   help="also train an action predictor (entry point in taskmon.action_predictors) for trials "
                        "recorded without an action timeline")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--force", action="store_true",
                   help="replace the models of an earlier fit in MODELS_DIR whole (default: refuse a non-empty folder)")
    p.add_argument("--strict", action="store_true",
                   help="an expectation bound that a nominal training trial violates is an error (default: a "
                        "warning naming the trial, the action and the time); nothing is written")
    p.add_argument("--fail-fast", action="store_true",
                   help="stop at the first trial that fails to load (default: report it, leave it out, fit on the "
                        f"others, and exit with code {EXIT_TRIALS_FAILED})")
    add_batch_options(p)
    return p


def calibration_words(info: dict) -> str:
    """One line on how a detector's threshold was chosen (mode, threshold, the trials it rests on)."""
    if info.get("mode") == "own":
        return f"its own threshold {info.get('threshold', float('nan')):.4g} (fixed rule or the plugin's own method)"
    if info.get("mode") != "trial":
        return f"{info.get('mode', 'frame')} threshold {info.get('threshold', float('nan')):.4g}"
    oof = f", {info['out_of_fold']} out of fold" if info.get("out_of_fold") else ""
    return (f"trial threshold {info['threshold']:.4g} on {info['trials']} nominal trials{oof}: "
            f"{info['alarmed']} alarm (target {info['target_trial_fpr']:g}, 95% upper bound "
            f"{info['fpr_upper_95']:.2g}){'' if info.get('resolved') else ', target not resolved'}"
            + (f"; set by a {info['tail'].get('tail', 'tail')} tail model at {info['level'] / info['order_level']:.2f}"
               f" times the order statistic" if info.get("method") == "tail" and info.get("tail")
               and info.get("order_level") else ""))


def run(args: argparse.Namespace) -> int:
    task = load_task(args.task)
    require_valid_configs(task)  # every config problem at its line, before any long work
    if not 0.0 <= args.target_fpr < 1.0:
        raise TaskmonError(f"--target-fpr must be in [0, 1), got {args.target_fpr}")
    if args.target_trial_fpr is not None and not 0.0 <= args.target_trial_fpr < 1.0:
        raise TaskmonError(f"--target-trial-fpr must be in [0, 1), got {args.target_trial_fpr}")
    only = [n.strip() for n in args.detectors.split(",") if n.strip()] if args.detectors else None
    task, detectors = detectors_for(task, only)
    result = fit_task(task, args.trials, args.out, detectors=detectors, target_fpr=args.target_fpr,
                      action_predictor=args.action_predictor, progress=not args.quiet, fail_fast=args.fail_fast,
                      force=args.force, target_trial_fpr=args.target_trial_fpr, engine=engine_of(args),
                      cache=cache_of(args), strict=args.strict)
    n = len(result.detectors)
    data = result.data
    print(f"fitted {n} detector{'s' if n != 1 else ''} for task {task.task} on "
          f"{len(data.nominal_train)} nominal trials ({len(data.calibration)} for calibration): {result.models_path}")
    for name, s in result.statistics["detectors"].items():
        print(f"  {name:<24} {s['type']:<20} fit {s['fit_s']:8.2f} s  calibrate {s['calibrate_s']:8.2f} s"
              f"  {calibration_words(s.get('calibration') or {})}")
    fusion = result.statistics.get("fusion") or {}
    if "level" in fusion:
        print(f"  fused alarm: thresholds of {', '.join(fusion['scaled'])} scaled by {fusion['level']:.3g} so "
              f"{fusion['alarmed']} of {fusion['trials']} nominal trials alarm (target {fusion['target_trial_fpr']:g}, "
              f"95% upper bound {fusion['fpr_upper_95']:.2g})")
    elif fusion.get("method") == "tail":
        print(f"  fused alarm (tail): {len(fusion.get('levels', {}))} learned detectors' thresholds set so their union "
              f"meets the target {fusion['target_trial_fpr']:g} (each at tail probability "
              f"{fusion.get('marginal_tail_p', float('nan')):.2g} of a log-normal fitted to {fusion['trials']} nominal "
              f"trials); {fusion['alarmed']} of {fusion['trials']} alarm")
    if "min_duration_s" in fusion:
        learned = fusion["min_duration_s"]
        print(f"  fusion.min_duration_s learned: {learned['min_duration_s']:.3f} s (longest nominal alarm "
              f"{learned['longest_nominal_run_s']:.3f} s over {learned['trials']} trials)")
    if result.violations:
        print(f"  {len(result.violations)} expectation bound(s) broken by nominal training trials (warnings above; "
              f"--strict makes them errors)")
    if data.skipped:
        total = len(data.skipped) + len({id(t) for t in data.labelled_train + data.calibration})
        print(summary_line(data.skipped, total))
        return EXIT_TRIALS_FAILED
    return 0
