"""Held-out check of the motion detectors: simulate -> fit -> eval on fresh seeds, per task.

For each task and seed this runs the user's commands, nothing else:

    taskmon simulate --task TASK --trials N --seed SEED --out DATA
    taskmon fit  --task TASK --trials DATA --out MODELS --detectors motion_expectation
    taskmon eval --task TASK --trials DATA --models MODELS --out EVAL

and collects from each ``metrics.json`` the pooled frame AUC-ROC / AUC-PR,
the trial-level precision / recall / F1 / FPR at the calibrated threshold,
the frame AUC-ROC of each failure mode, and the fit time written in
``models.json``. The result is ``heldout_<detectors>.json`` and ``.md`` (one
row per task and seed, and the median over seeds) under ``--out``; the
simulated data is shared between detector selections.

Seeds 11 and 12 were used while the detector was designed (and 21 for one
early look); report numbers from other seeds (the defaults, 31 and 32, as in
docs/motion.md) as the held-out ones. About 25 minutes on two cores.

    python benchmarks/motion_heldout.py --out runs/heldout                  # 3 tasks x 2 seeds x 56 trials
    python benchmarks/motion_heldout.py --tasks handover_h2r --seeds 23 --out runs/heldout
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from statistics import median

TASKS = ("bookshelf_place", "handover_r2h", "handover_h2r")


def taskmon(*args: str) -> None:
    """Run one taskmon command with this interpreter; a failure stops the benchmark with its output."""
    cmd = [sys.executable, "-m", "taskmon", *args]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"failed ({done.returncode}): {' '.join(cmd)}\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")


def one_run(task: str, seed: int, trials: int, size: str, detectors: str, root: Path, reuse: bool) -> dict:
    slug = detectors.replace(",", "+")
    data = root / f"{task}_s{seed}" / "data"  # the same data serves every detector selection
    models, evaluation = root / f"{task}_s{seed}" / f"models_{slug}", root / f"{task}_s{seed}" / f"eval_{slug}"
    started = time.perf_counter()
    if not (reuse and (data / "split.json").exists()):
        taskmon("simulate", "--task", task, "--trials", str(trials), "--seed", str(seed), "--size", size,
                "--out", str(data))
    simulated = time.perf_counter()
    if not (reuse and (models / "models.json").exists()):
        taskmon("fit", "--task", task, "--trials", str(data), "--out", str(models), "--detectors", detectors,
                "--quiet")
    fitted = time.perf_counter()
    taskmon("eval", "--task", task, "--trials", str(data), "--models", str(models), "--out", str(evaluation),
            "--quiet")
    metrics = json.loads((evaluation / "metrics.json").read_text())
    fit = json.loads((models / "models.json").read_text())["fit"]
    row = {"task": task, "seed": seed, "trials": trials, "size": size,
           "test_trials": metrics["n_trials"], "failed_test_trials": metrics["n_failed_trials"],
           "nominal_train_trials": fit["nominal_train_trials"], "calibration_trials": fit["calibration_trials"],
           "fit_s": {name: round(s["fit_s"] + s.get("calibrate_s", 0.0), 1) for name, s in fit["detectors"].items()},
           "wall_s": {"simulate": round(simulated - started, 1), "fit": round(fitted - simulated, 1),
                      "eval": round(time.perf_counter() - fitted, 1)},
           "detectors": {}}
    for name in [*metrics["detectors"], "fused"]:
        entry = metrics[name]
        row["detectors"][name] = {
            "frame_auc_roc": entry["frame_auc_roc"], "frame_auc_pr": entry["frame_auc_pr"],
            "precision": entry["precision"], "recall": entry["recall"], "f1": entry["f1"], "fpr": entry["fpr"],
            "per_failure_mode": {m: v["frame_auc_roc"] for m, v in entry.get("per_failure_mode", {}).items()}}
    return row


def _f(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def markdown(rows: list[dict], detector: str) -> str:
    lines = [f"Detector `{detector}`, frame AUC-ROC per failure mode in the last column.", "",
             "| task | seed | frame AUC-ROC | AUC-PR | trial precision | recall | F1 | FPR | fit + calibrate s "
             "| per failure mode |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        d = r["detectors"][detector]
        modes = ", ".join(f"{m} {_f(v)}" for m, v in sorted(d["per_failure_mode"].items()))
        lines.append(f"| {r['task']} | {r['seed']} | {_f(d['frame_auc_roc'])} | {_f(d['frame_auc_pr'])} | "
                     f"{_f(d['precision'])} | {_f(d['recall'])} | {_f(d['f1'])} | {_f(d['fpr'])} | "
                     f"{r['fit_s'].get(detector, '-')} | {modes} |")
    for task in dict.fromkeys(r["task"] for r in rows):
        aucs = [r["detectors"][detector]["frame_auc_roc"] for r in rows if r["task"] == task]
        aucs = [a for a in aucs if a is not None]
        if aucs:
            lines.append(f"| {task} | median of {len(aucs)} | {median(aucs):.3f} | | | | | | | |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", nargs="*", default=list(TASKS))
    ap.add_argument("--seeds", nargs="*", type=int, default=[31, 32])
    ap.add_argument("--trials", type=int, default=56)
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--detectors", default="motion_expectation", help="comma-separated, passed to taskmon fit")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--reuse", action="store_true", help="keep data and models already under --out")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    slug = args.detectors.replace(",", "+")
    rows = []
    for task in args.tasks:
        for seed in args.seeds:
            row = one_run(task, seed, args.trials, args.size, args.detectors, args.out, args.reuse)
            rows.append(row)
            d = row["detectors"]["fused"]
            print(f"{task} seed {seed}: fused frame AUC-ROC {_f(d['frame_auc_roc'])}, "
                  f"per mode {d['per_failure_mode']}, fit {row['fit_s']} s", flush=True)
            (args.out / f"heldout_{slug}.json").write_text(json.dumps(rows, indent=1))  # a cut-short run keeps rows
    text = "".join(markdown(rows, name) + "\n" for name in [*args.detectors.split(","), "fused"])
    (args.out / f"heldout_{slug}.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
