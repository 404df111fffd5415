"""Frame-quantile against trial-level calibration, per detector and fused, on fresh simulator seeds.

For each simulated bundled task: simulate a dataset (fresh seeds, not the
tests'), fit the task's detectors once (plus, with ``--residuals``, the
thesis residuals camera_residual, body_residual and flow_prediction on the
tasks with video), calibrate them twice in the same run -- the frame mode
(the (1 - target_fpr) quantile of nominal frame scores) and the trial mode
(``--target-trial-fpr``, out-of-fold scores of the training trials, then the
fused calibration of :mod:`taskmon.pipeline.calibration`) -- and score the
held-out test trials once. Both modes are timed with the calibration
trials' features already computed (they are scored once, untimed, first),
so the ratio compares the calibration work, not who computed the features.

``--heldout-nominal N`` simulates a second, nominal-only set (failure rate 0,
``--heldout-seed``) scored with the test split: the trial false-alarm rate is
measured on every nominal trial of both, recall on the test split's failed
trials. A 5 % target needs about 60 held-out nominal trials to be checked
(0 alarms in N bound the rate below about 3/N at 95 %), a 1 % target
hundreds. Reported, per mode, for every detector alone and
fused (the YAML's detectors, each residual added to them, and all of them):
trial false-alarm rate on the held-out nominal trials (with its one-sided 95 %
upper bound), recall on the failed ones, fused frame AUC-ROC, and the
calibration seconds of both modes with their ratio.

A trial alarms when its score stays at or above the threshold for the
task's ``fusion.min_duration_s`` (the monitor's persistence,
:func:`taskmon.detectors.score.windowed_max`); the frame scores are the
detectors' own (end-of-action checks of the expectations count in neither
mode, so the two modes are compared on the same footing).

    python benchmarks/calibration.py --quick                       # bookshelf only, a few minutes on 2 cores
    python benchmarks/calibration.py --out runs/calibration        # every simulated task, 1 % target
    python benchmarks/calibration.py --residuals --tasks bookshelf_place
    python benchmarks/calibration.py --trials 60 --heldout-nominal 100 --seed 5200 --target-trial-fpr 0.05

Results land in OUT/calibration.json; a table is printed.
"""

from __future__ import annotations

import argparse
import copy
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from taskmon.detectors.score import fpr_upper_bound, windowed_max
from taskmon.features.store import shared_features
from taskmon.metrics.anomaly import auc_roc
from taskmon.pipeline.calibration import calibrate_fusion
from taskmon.pipeline.fit import calibrate_detector, detectors_for, select_trials
from taskmon.task import load_task
from taskmon.tracking.durations import expected_durations
from taskmon.trial.layouts import find_trials, load_trial

TASKS = ("bookshelf_place", "handover_r2h", "handover_h2r", "armbench_pick_place")
RESIDUALS = ("camera_residual", "body_residual", "flow_prediction")
VIDEO_TASKS = ("bookshelf_place", "handover_r2h", "handover_h2r")


def simulate(task: str, out: Path, trials: int, seed: int, size: str, failure_rate: float, workers: int = 1) -> None:
    if (out / "split.json").exists():
        return
    cmd = [sys.executable, "-m", "taskmon", "simulate", "--task", task, "--trials", str(trials), "--seed", str(seed),
           "--size", size, "--failure-rate", str(failure_rate), "--out", str(out), "--force",
           "--workers", str(workers)]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"failed: {' '.join(cmd)}\n{done.stderr[-2000:]}")


def alarms(scores, calibration, per_action: bool, window: float) -> bool:
    norm = scores.normalised(calibration, per_action)
    return bool(windowed_max(scores.times, norm, scores.action_ids, window) >= 1.0)


def fused_alarm(rows, detectors, window: float) -> tuple[bool, np.ndarray]:
    stacked = np.vstack([rows[d.instance_name].normalised(d.calibration, d.per_action_thresholds) for d in detectors])
    finite = np.isfinite(stacked)
    fused = np.where(finite.any(axis=0), np.max(np.where(finite, stacked, -np.inf), axis=0), np.nan)
    first = rows[detectors[0].instance_name]
    return bool(windowed_max(first.times, fused, first.action_ids, window) >= 1.0), fused


def rates(flags: list[bool], failed: list[bool]) -> dict:
    nominal = [f for f, bad in zip(flags, failed) if not bad]
    failures = [f for f, bad in zip(flags, failed) if bad]
    alarmed = int(sum(nominal))
    return {"trial_fpr": round(alarmed / len(nominal), 4) if nominal else None, "nominal_alarmed": alarmed,
            "nominal_trials": len(nominal), "fpr_upper_95": round(fpr_upper_bound(alarmed, len(nominal)), 4),
            "recall": round(sum(failures) / len(failures), 4) if failures else None, "failed_trials": len(failures)}


def run_task(name: str, args: argparse.Namespace, out: Path) -> dict:
    data_dir = out / name / "data"
    simulate(name, data_dir, args.trials, args.seed, args.size, args.failure_rate, args.workers)
    heldout_dir = out / name / "heldout_nominal"
    if args.heldout_nominal:
        simulate(name, heldout_dir, args.heldout_nominal, args.heldout_seed, args.size, 0.0, args.workers)
    task = load_task(name)
    extra = [r for r in RESIDUALS if args.residuals and name in VIDEO_TASKS and r in args.residual_names]
    base = [s.instance_name for s in task.detectors]
    task, detectors = detectors_for(task, [*base, *extra] if extra else None)
    window = task.fusion.min_duration()
    data = select_trials(data_dir)
    durations = expected_durations(task, data.nominal_train)
    result: dict = {"detectors": {}, "fused": {}, "window_s": window,
                    "nominal_train": len(data.nominal_train), "calibration_trials": len(data.calibration)}
    modes = ["frame", *(f"trial@{t:g}" for t in args.target_trial_fpr)]
    cals: dict[str, dict] = {m: {} for m in modes}
    seconds = {m: 0.0 for m in modes}
    with shared_features():
        for d in detectors:
            d.expected_durations = dict(durations)
            start = time.perf_counter()
            d.fit(data.labelled_train if d.learns_from_failures else data.nominal_train)
            result["detectors"].setdefault(d.instance_name, {})["fit_s"] = round(time.perf_counter() - start, 2)
            trial_scores = None
            for trial in data.calibration:  # untimed: both modes then find the features warm (not only the second)
                d.trial_scores(trial)
            for mode, target in zip(modes, [None, *args.target_trial_fpr]):
                start = time.perf_counter()
                info = calibrate_detector(d, data, args.target_fpr, target, None)
                seconds[mode] += time.perf_counter() - start
                cals[mode][d.instance_name] = copy.deepcopy(d.calibration)
                if target is not None:
                    result["detectors"][d.instance_name][f"calibration {mode}"] = info
                    trial_scores = trial_scores or list(d.calibration_scores)
            d.calibration_scores = trial_scores or d.calibration_scores
        paths = [*find_trials(data_dir, "test"), *(find_trials(heldout_dir) if args.heldout_nominal else [])]
        scores, failed, labels = [], [], []
        for path in paths:  # one trial in memory at a time: a held-out set of hundreds fits
            trial = load_trial(path)
            scores.append({d.instance_name: d.trial_scores(trial) for d in detectors})
            bad = trial.labels.is_nominal is False
            failed.append(bad)
            labels.append(trial.labels.frame_mask(trial.n_frames) if bad else np.zeros(trial.n_frames, bool))
    result["test_trials"] = len(paths)
    result["heldout_nominal_trials"] = args.heldout_nominal
    for bad, lab in zip(failed, labels):
        if bad and not lab.any():
            lab[:] = True
    label_all = np.concatenate(labels)
    for d in detectors:
        entry = result["detectors"][d.instance_name]
        for mode in modes:
            flags = [alarms(row[d.instance_name], cals[mode][d.instance_name], d.per_action_thresholds, window)
                     for row in scores]
            entry[mode] = rates(flags, failed)
        raw = np.concatenate([row[d.instance_name].values for row in scores])
        entry["frame_auc_roc"] = round(auc_roc(label_all, np.nan_to_num(raw, nan=-np.inf)), 4)
    seen: set[int] = set()
    nominal = [t for t in [*data.nominal_train, *data.calibration] if not (id(t) in seen or seen.add(id(t)))]
    sets = {"default": base}
    for r in extra:
        sets[f"default+{r}"] = [*base, r]
    if len(extra) > 1:
        sets["default+all residuals"] = [*base, *extra]
    by_name = {d.instance_name: d for d in detectors}
    for label, names in sets.items():
        chosen = [by_name[n] for n in names]
        entry: dict = {"detectors": names}
        for mode, target in zip(modes, [None, *args.target_trial_fpr]):
            for d in chosen:
                d.calibration = copy.deepcopy(cals[mode][d.instance_name])
            if target is not None and len(chosen) > 1:
                entry[f"fused_calibration {mode}"] = calibrate_fusion(task, chosen, nominal, target, window)
            flags, fused = [], []
            for row in scores:
                flag, values = fused_alarm(row, chosen, window)
                flags.append(flag)
                fused.append(values)
            entry[mode] = rates(flags, failed)
            entry[mode]["frame_auc_roc"] = round(auc_roc(label_all, np.nan_to_num(np.concatenate(fused),
                                                                                   nan=-np.inf)), 4)
        result["fused"][label] = entry
    result["calibrate_s"] = {k: round(v, 2) for k, v in seconds.items()}
    result["calibrate_s"]["features_warm"] = True  # the calibration trials were scored once before timing
    result["calibrate_s"]["trial_over_frame"] = round(seconds[modes[1]] / max(seconds["frame"], 1e-9), 2)
    result["modes"] = modes
    return result


def table(results: dict) -> list[str]:
    lines = ["| task | what | mode | trial FPR (95% up) | recall | fused frame AUC |", "|---|---|---|---|---|---|"]

    def cell(r: dict) -> str:
        return f"{r['trial_fpr']:.3f} ({r['nominal_alarmed']}/{r['nominal_trials']}, {r['fpr_upper_95']:.3f})"

    for task, res in results.items():
        for name, entry in res["detectors"].items():
            for mode in res["modes"]:
                lines.append(f"| {task} | {name} | {mode} | {cell(entry[mode])} | {entry[mode]['recall']} | "
                             f"({entry['frame_auc_roc']}) |")
        for name, entry in res["fused"].items():
            for mode in res["modes"]:
                r = entry[mode]
                lines.append(f"| {task} | fused {name} | {mode} | {cell(r)} | {r['recall']} | {r['frame_auc_roc']} |")
        c = res["calibrate_s"]
        lines.append(f"| {task} | calibrate seconds | {', '.join(f'{m} {c[m]}' for m in res['modes'])} | "
                     f"ratio {c['trial_over_frame']} | | |")
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/calibration"))
    parser.add_argument("--tasks", nargs="*", default=list(TASKS))
    parser.add_argument("--trials", type=int, default=160)
    parser.add_argument("--failure-rate", type=float, default=0.25)
    parser.add_argument("--seed", type=int, default=7301, help="fresh seeds: not the ones in tests/")
    parser.add_argument("--heldout-nominal", type=int, default=0, metavar="N",
                        help="also simulate N nominal trials (failure rate 0, --heldout-seed) that only the "
                             "trial false-alarm rate is measured on: a 5 %% target needs about 60 to be checked")
    parser.add_argument("--heldout-seed", type=int, default=None, help="seed of the held-out set (default seed + 1)")
    parser.add_argument("--workers", type=int, default=1, help="simulator processes")
    parser.add_argument("--size", default="160x120")
    parser.add_argument("--target-fpr", type=float, default=0.01, help="frame mode's frame false-positive rate")
    parser.add_argument("--target-trial-fpr", type=float, nargs="+", default=[0.01],
                        help="one or more trial-level targets (each calibrated in the same run)")
    parser.add_argument("--residuals", action="store_true", help="also measure the thesis residuals")
    parser.add_argument("--residual-names", nargs="*", default=list(RESIDUALS))
    parser.add_argument("--quick", action="store_true",
                        help="bookshelf_place only, 48 trials at 96x72 (a few minutes on two cores)")
    args = parser.parse_args()
    if args.heldout_seed is None:
        args.heldout_seed = args.seed + 1
    if args.quick:
        args.tasks, args.trials, args.size = ["bookshelf_place"], 48, "96x72"
    args.out.mkdir(parents=True, exist_ok=True)
    results: dict = {}
    for name in args.tasks:
        start = time.perf_counter()
        results[name] = run_task(name, args, args.out)
        results[name]["seconds"] = round(time.perf_counter() - start, 1)
        path = args.out / "calibration.json"
        earlier = json.loads(path.read_text()) if path.exists() else {}
        runs = {**earlier.get("results", {}), **results}  # tasks measured by earlier calls into the same OUT stay
        path.write_text(json.dumps({"args": {**earlier.get("args", {}), **{k: str(v) for k, v in vars(args).items()}},
                                    "results": runs}, indent=1, default=str))
        print("\n".join(table({name: results[name]})), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
