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
    python benchmarks/calibration.py --tasks tabletop_bin_place --trials 40 --heldout-nominal 60 --seed 7301 \
        --target-trial-fpr 0.05 0.01 --residuals --residual-names camera_residual body_residual --out runs/c
    python benchmarks/calibration.py --tasks tabletop_bin_place --out runs/c --from-scores \
        --target-trial-fpr 0.05 0.01                                # the metrics again, in seconds

With several learned detectors fused, every trial target is calibrated with
each of ``--fusion-methods`` (default both: ``tail``, what ``taskmon fit``
does, and ``common``, the single common factor it did before), on the same
scores, so before and after are compared in one run. Every raw score the
metrics come from is kept in OUT/TASK/scores.json; ``--from-scores``
recomputes the metrics from it without simulating, fitting or scoring: each
learned detector's own trial-mode calibration too (from the calibration
scores it kept, with the current code), then the fused calibrations.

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

from taskmon.detectors.contract import TrialScores, frame_calibration, trial_calibration
from taskmon.detectors.score import Calibration, fpr_upper_bound, windowed_max
from taskmon.features.store import shared_features
from taskmon.metrics.anomaly import auc_roc
from taskmon.pipeline.calibration import FUSION_METHODS, FusedScores, calibrate_fusion
from taskmon.pipeline.fit import calibrate_detector, detectors_for, select_trials
from taskmon.task import load_task
from taskmon.tracking.durations import expected_durations
from taskmon.trial.layouts import find_trials, load_trial

TASKS = ("bookshelf_place", "handover_r2h", "handover_h2r", "armbench_pick_place", "tabletop_bin_place")
RESIDUALS = ("camera_residual", "body_residual", "flow_prediction")
VIDEO_TASKS = ("bookshelf_place", "handover_r2h", "handover_h2r", "tabletop_bin_place")
SCORES_FILE = "scores.json"  # every raw score the metrics are computed from (``--from-scores`` reads it back)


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


def _scores_json(s: TrialScores) -> dict:
    return {"name": s.name, "trial_id": s.trial_id, "out_of_fold": s.out_of_fold, "times": s.times.tolist(),
            "action_ids": s.action_ids.tolist(), "values": s.values.tolist()}


def _scores_back(data: dict) -> TrialScores:
    out = TrialScores.__new__(TrialScores)
    out.name, out.trial_id, out.out_of_fold = data["name"], int(data["trial_id"]), bool(data["out_of_fold"])
    out.times = np.asarray(data["times"], dtype=np.float64)
    out.action_ids = np.asarray(data["action_ids"], dtype=np.int64)
    out.values = np.asarray([np.nan if v is None else v for v in data["values"]], dtype=np.float64)
    return out


def score_task(name: str, args: argparse.Namespace, out: Path) -> dict:
    """Simulate, fit, calibrate (frame and trial modes) and score the test trials: every raw score, saved.

    The expensive part; what the metrics need lands in OUT/TASK/scores.json, so that
    :func:`evaluate_task` (and ``--from-scores``) computes them again in seconds with other fusion
    methods or code.
    """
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
    modes = ["frame", *(f"trial@{t:g}" for t in args.target_trial_fpr)]
    saved: dict = {"task": name, "base": base, "extra": extra, "window_s": window, "modes": modes,
                   "targets": [None, *args.target_trial_fpr], "detectors": {},
                   "nominal_train": len(data.nominal_train), "calibration_trials": len(data.calibration),
                   "calibrations": {m: {} for m in modes}, "calibration_scores": {}, "nominal_scores": {}}
    seconds = {m: 0.0 for m in modes}
    seen: set[int] = set()
    nominal = [t for t in [*data.nominal_train, *data.calibration] if not (id(t) in seen or seen.add(id(t)))]
    with shared_features():
        for d in detectors:
            d.expected_durations = dict(durations)
            start = time.perf_counter()
            d.fit(data.labelled_train if d.learns_from_failures else data.nominal_train)
            saved["detectors"].setdefault(d.instance_name, {})["fit_s"] = round(time.perf_counter() - start, 2)
            trial_scores = None
            for trial in data.calibration:  # untimed: both modes then find the features warm (not only the second)
                d.trial_scores(trial)
            for mode, target in zip(modes, saved["targets"]):
                start = time.perf_counter()
                info = calibrate_detector(d, data, args.target_fpr, target, None)
                seconds[mode] += time.perf_counter() - start
                saved["calibrations"][mode][d.instance_name] = d.calibration.to_json() if d.calibration else None
                if target is not None:
                    saved["detectors"][d.instance_name][f"calibration {mode}"] = info
                    trial_scores = trial_scores or list(d.calibration_scores)
            if trial_scores:  # the kept (out-of-fold) scores the fused calibration reads
                saved["calibration_scores"][d.instance_name] = [_scores_json(s) for s in trial_scores]
            elif len(saved["targets"]) > 1:  # fixed thresholds: the fused calibration replays it on the nominal trials
                saved["nominal_scores"][d.instance_name] = [_scores_json(d.trial_scores(t)) for t in nominal]
        paths = [*find_trials(data_dir, "test"), *(find_trials(heldout_dir) if args.heldout_nominal else [])]
        saved["test"] = []
        for path in paths:  # one trial in memory at a time: a held-out set of hundreds fits
            trial = load_trial(path)
            bad = trial.labels.is_nominal is False
            labels = trial.labels.frame_mask(trial.n_frames) if bad else np.zeros(trial.n_frames, bool)
            if bad and not labels.any():
                labels[:] = True
            saved["test"].append({"trial": trial.name, "failed": bad, "labels": labels.astype(int).tolist(),
                                  "scores": {d.instance_name: _scores_json(d.trial_scores(trial)) for d in detectors}})
    saved["heldout_nominal_trials"] = args.heldout_nominal
    saved["calibrate_s"] = {k: round(v, 2) for k, v in seconds.items()}
    saved["calibrate_s"]["features_warm"] = True  # the calibration trials were scored once before timing
    saved["calibrate_s"]["trial_over_frame"] = round(seconds[modes[1]] / max(seconds["frame"], 1e-9), 2) \
        if len(modes) > 1 else None
    (out / name).mkdir(parents=True, exist_ok=True)
    (out / name / SCORES_FILE).write_text(json.dumps(saved))
    return saved


def evaluate_task(saved: dict, methods: list[str]) -> dict:
    """Every metric of one task from its saved scores: per detector and fused, each mode and fusion method."""
    task, detectors = detectors_for(load_task(saved["task"]), [*saved["base"], *saved["extra"]]
                                    if saved["extra"] else None)
    window, modes, targets = saved["window_s"], saved["modes"], saved["targets"]
    cals = {m: {k: Calibration.from_json(v) if v else None for k, v in saved["calibrations"][m].items()}
            for m in modes}
    kept = {k: [_scores_back(s) for s in v] for k, v in saved["calibration_scores"].items()}
    fixed = {k: {int(s["trial_id"]): _scores_back(s) for s in v} for k, v in saved["nominal_scores"].items()}
    scores = [{k: _scores_back(v) for k, v in row["scores"].items()} for row in saved["test"]]
    failed = [bool(row["failed"]) for row in saved["test"]]
    label_all = np.concatenate([np.asarray(row["labels"], dtype=bool) for row in saved["test"]])
    result: dict = {"detectors": {k: dict(v) for k, v in saved["detectors"].items()}, "fused": {},
                    "window_s": window, "nominal_train": saved["nominal_train"],
                    "calibration_trials": saved["calibration_trials"], "test_trials": len(scores),
                    "heldout_nominal_trials": saved["heldout_nominal_trials"], "calibrate_s": saved["calibrate_s"],
                    "modes": modes, "methods": methods}
    for d in detectors:
        d.calibration_scores = kept.get(d.instance_name, [])
        entry = result["detectors"][d.instance_name]
        order = recalibrate(d, cals, modes, targets, window, entry) if d.calibration_scores else {}
        for mode in modes:
            flags = [alarms(row[d.instance_name], cals[mode][d.instance_name], d.per_action_thresholds, window)
                     for row in scores]
            entry[mode] = rates(flags, failed)
            if mode in order:  # the same run's baseline: the order statistic alone (the rule before the tail model)
                flags = [alarms(row[d.instance_name], order[mode], d.per_action_thresholds, window) for row in scores]
                entry[f"{mode} order statistic"] = rates(flags, failed)
        raw = np.concatenate([row[d.instance_name].values for row in scores])
        entry["frame_auc_roc"] = round(auc_roc(label_all, np.nan_to_num(raw, nan=-np.inf)), 4)
    sets = {"default": saved["base"]}
    for r in saved["extra"]:
        sets[f"default+{r}"] = [*saved["base"], r]
    if len(saved["extra"]) > 1:
        sets["default+all residuals"] = [*saved["base"], *saved["extra"]]
    by_name = {d.instance_name: d for d in detectors}
    for label, names in sets.items():
        chosen = [by_name[n] for n in names]
        entry: dict = {"detectors": names}
        for mode, target in zip(modes, targets):
            for method in ([None] if target is None or len(chosen) < 2 else methods):
                key = mode if method is None else f"{mode} {method}"
                for d in chosen:
                    d.calibration = copy.deepcopy(cals[mode][d.instance_name])
                if method is not None:
                    entry[f"fused_calibration {key}"] = calibrate_fusion(
                        task, chosen, [], target, window, method=method,
                        scores=saved_fused_scores(chosen, kept, fixed))
                flags, fused = [], []
                for row in scores:
                    flag, values = fused_alarm(row, chosen, window)
                    flags.append(flag)
                    fused.append(values)
                entry[key] = rates(flags, failed)
                entry[key]["frame_auc_roc"] = round(auc_roc(label_all, np.nan_to_num(np.concatenate(fused),
                                                                                      nan=-np.inf)), 4)
        result["fused"][label] = entry
    return result


def recalibrate(d, cals: dict, modes: list, targets: list, window: float, entry: dict) -> dict:
    """A learned detector's own trial-mode calibrations again, from its saved calibration scores, with this code.

    The scores are those ``Detector.calibrate`` kept (out of fold where it folded), so the frame quantile and the
    trial level are what ``taskmon fit`` would compute now. The order statistic's level is checked against the
    level the saved run chose (the same rule before the tail model): a mismatch means the scores are not those.
    Returns, per mode where a tail model set the level, the calibration at the order statistic alone.
    """
    order_only: dict = {}
    for mode, target in zip(modes, targets):
        saved = cals[mode].get(d.instance_name)
        if target is None or saved is None:
            continue
        frame = frame_calibration(d.calibration_scores, saved.target_fpr, d.per_action_thresholds)
        new = trial_calibration(frame, d.calibration_scores, target, d.per_action_thresholds, window, d.instance_name)
        order = new.trial.order_level if new.trial.order_level is not None else new.trial.level
        if saved.trial is not None and abs(order - saved.trial.level) > 1e-6 * max(abs(saved.trial.level), 1.0):
            print(f"warning: {d.instance_name} {mode}: the order statistic from the saved scores ({order:.6g}) is not "
                  f"the saved level ({saved.trial.level:.6g})", file=sys.stderr)
        entry[f"trial level {mode}"] = {**new.trial.to_json(), "saved_level": None if saved.trial is None
                                        else saved.trial.level}
        cals[mode][d.instance_name] = new
        if new.trial.method == "tail":
            order_only[mode] = new.scaled(order / new.trial.level)
    return order_only


def saved_fused_scores(chosen, kept: dict, fixed: dict) -> FusedScores:
    """What :func:`taskmon.pipeline.calibration.fused_scores` would replay, from the saved scores."""
    movable = [d for d in chosen if kept.get(d.instance_name)]
    keys = [s.trial_id for s in kept[movable[0].instance_name]] if movable else \
        list(next(iter(fixed.values()), {}))
    for d in movable[1:]:
        have = {s.trial_id for s in kept[d.instance_name]}
        keys = [k for k in keys if k in have]
    by_key = {d.instance_name: {s.trial_id: s for s in kept[d.instance_name]} for d in movable}
    out = FusedScores()
    for key in keys:
        row = {d.instance_name: (by_key.get(d.instance_name) or fixed.get(d.instance_name, {})).get(key)
               for d in chosen}
        if all(v is not None for v in row.values()) and len({len(v.values) for v in row.values()}) == 1:
            out.trials.append(row)
    return out


def table(results: dict) -> list[str]:
    lines = ["| task | what | mode | trial FPR (95% up) | recall | fused frame AUC |", "|---|---|---|---|---|---|"]

    def cell(r: dict) -> str:
        return f"{r['trial_fpr']:.3f} ({r['nominal_alarmed']}/{r['nominal_trials']}, {r['fpr_upper_95']:.3f})"

    for task, res in results.items():
        for name, entry in res["detectors"].items():
            for mode in [m for m in entry if m in res["modes"] or m.removesuffix(" order statistic") in res["modes"]]:
                lines.append(f"| {task} | {name} | {mode} | {cell(entry[mode])} | {entry[mode]['recall']} | "
                             f"({entry['frame_auc_roc']}) |")
        for name, entry in res["fused"].items():
            for mode in [k for k in entry if k in res["modes"] or k.split(" ")[0] in res["modes"]]:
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
    parser.add_argument("--fusion-methods", nargs="+", default=list(FUSION_METHODS), choices=FUSION_METHODS,
                        help="how the fused alarm of several detectors is calibrated, each in the same run "
                             "(taskmon.pipeline.calibration.calibrate_fusion; common: the old common factor)")
    parser.add_argument("--from-scores", action="store_true",
                        help="no simulation or fit: recompute every metric from OUT/TASK/scores.json of an "
                             "earlier run (seconds; e.g. after a change to the fused calibration)")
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
        scores_file = args.out / name / SCORES_FILE
        if args.from_scores and not scores_file.exists():
            sys.exit(f"{scores_file}: no saved scores (run without --from-scores first)")
        saved = json.loads(scores_file.read_text()) if args.from_scores else score_task(name, args, args.out)
        results[name] = evaluate_task(saved, args.fusion_methods)
        results[name]["seconds"] = round(time.perf_counter() - start, 1)
        results[name]["from_scores"] = bool(args.from_scores)
        path = args.out / "calibration.json"
        earlier = json.loads(path.read_text()) if path.exists() else {}
        runs = {**earlier.get("results", {}), **results}  # tasks measured by earlier calls into the same OUT stay
        path.write_text(json.dumps({"args": {**earlier.get("args", {}), **{k: str(v) for k, v in vars(args).items()}},
                                    "results": runs}, indent=1, default=str))
        print("\n".join(table({name: results[name]})), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
