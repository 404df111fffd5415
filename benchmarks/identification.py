"""Failure identification, persistence and confidence on fresh simulator seeds (issue 14's benchmark).

For every simulated bundled task: simulate, move a share of the failed trials
into the labelled ``val`` split (so ``fit`` can learn an identifier from them
and calibrate the confidence), fit with the task's own detectors, evaluate on
``test``, and print per task:

- symbolic / learned identification accuracy over detected failed trials;
- frame AUC-ROC of every lasting failure mode (``persists: true``) and of the others;
- trial FPR and recall; the confidence's expected calibration error.

    python benchmarks/identification.py --seed 31 --out runs/ident_31
    python benchmarks/identification.py --seed 31 --out runs/ident_31 --tasks bookshelf_place

Use seeds you did not design on. Several minutes per task on two cores.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

TASKS = ("bookshelf_place", "handover_r2h", "handover_h2r", "armbench_pick_place", "tabletop_bin_place")


def taskmon(*args: str) -> None:
    cmd = [sys.executable, "-m", "taskmon", *args]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"failed ({done.returncode}): {' '.join(cmd)}\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")


def label_failures_for_fit(data: Path, share: float, seed: int) -> int:
    """Move ``share`` of the failed test trials (at least one per mode where possible) into val."""
    marker = data.parent / "labelled_failures.json"  # split.json takes only train/val/test
    if marker.exists():
        return int(json.loads(marker.read_text())["moved"])
    split = json.loads((data / "split.json").read_text())
    rng = np.random.default_rng(seed)
    by_mode: dict[str, list[str]] = {}
    for name in split["test"]:
        labels = json.loads((data / name / "labels" / f"{name}.json").read_text())
        if labels.get("outcome", 0):
            by_mode.setdefault(str(labels.get("outcome_name")), []).append(name)
    moved = []
    for names in by_mode.values():
        k = int(round(share * len(names)))
        moved += [names[i] for i in rng.permutation(len(names))[:k]]
    split["test"] = [n for n in split["test"] if n not in moved]
    split["val"] = sorted(split["val"] + moved)
    (data / "split.json").write_text(json.dumps(split, indent=1))
    marker.write_text(json.dumps({"moved": len(moved), "trials": sorted(moved)}))
    return len(moved)


def run_task(task: str, out: Path, trials: int, seed: int, size: str, share: float) -> dict:
    root = out / task
    data, models, evaluation = root / "data", root / "models", root / "eval"
    if not (data / "split.json").exists():
        taskmon("simulate", "--task", task, "--trials", str(trials), "--seed", str(seed), "--size", size,
                "--out", str(data))
    moved = label_failures_for_fit(data, share, seed)
    if not (models / "models.json").exists():
        taskmon("fit", "--task", task, "--trials", str(data), "--out", str(models), "--quiet")
    taskmon("eval", "--task", task, "--trials", str(data), "--models", str(models), "--out", str(evaluation),
            "--split", "test", "--quiet")
    metrics = json.loads((evaluation / "metrics.json").read_text())
    fused = metrics["fused"]
    from taskmon.task.loading import load_task, resolve_task_path

    lasting = {m.name for m in load_task(resolve_task_path(task)).failure_modes if m.persists}
    ident = fused["identification"]
    row = {"labelled_failures_in_val": moved, "detected_failed": ident["symbolic"]["detected_failed_trials"],
           "symbolic": ident["symbolic"]["accuracy"], "learned": ident.get("learned", {}).get("accuracy"),
           "trial_fpr": fused["fpr"], "trial_recall": fused["recall"], "frame_auc": fused["frame_auc_roc"],
           "ece": fused["confidence"]["expected_calibration_error"],
           "lasting_auc": {m: v["frame_auc_roc"] for m, v in fused["per_failure_mode"].items() if m in lasting},
           "passing_auc": {m: v["frame_auc_roc"] for m, v in fused["per_failure_mode"].items() if m not in lasting},
           "confusion_symbolic": ident["symbolic"]["confusion"],
           "confusion_learned": ident.get("learned", {}).get("confusion")}
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seed", type=int, default=31)
    parser.add_argument("--trials", type=int, default=60)
    parser.add_argument("--size", default="160x120")
    parser.add_argument("--labelled-share", type=float, default=0.4,
                        help="share of each mode's failed trials moved into val for fit to learn from")
    parser.add_argument("--tasks", default=",".join(TASKS))
    args = parser.parse_args()
    result = {}
    for task in args.tasks.split(","):
        result[task] = row = run_task(task, args.out, args.trials, args.seed, args.size, args.labelled_share)
        fmt = {k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items() if not k.startswith("conf")}
        print(task, json.dumps(fmt), flush=True)
    (args.out / "identification.json").write_text(json.dumps(result, indent=1))
    print("task                 detected symbolic learned trial_fpr recall frame_auc   ece  lasting AUC (min)")
    for task, r in result.items():
        low = min(r["lasting_auc"].values()) if r["lasting_auc"] else float("nan")
        learned = "-" if r["learned"] is None else f"{r['learned']:.2f}"
        print(f"{task:22s} {r['detected_failed']:6d} {r['symbolic']:8.2f} {learned:>7s} {r['trial_fpr']:9.2f} "
              f"{r['trial_recall']:6.2f} {r['frame_auc']:9.3f} {r['ece']:5.2f} {low:8.3f}")


if __name__ == "__main__":
    main()
