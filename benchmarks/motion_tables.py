"""Thesis Tables 4.4 (Bookshelf) and 4.5 (Handover) on simulated data, through simulate -> fit -> eval.

For each flow input variant (plain, registered, masked, masked registered)
a probabilistic U-Net is fitted; e_c, e_b, the copy baseline and taskmon's
task-aware motion expectation are fitted beside them. ``taskmon eval``
writes every detector's per-frame raw score (scores.npz); the table rows
combine them as the thesis does (section 4.3.4):

- rows with the U-Net, strategy "binary threshold" (Eq. 4.9): 1 when a
  selected kinematic error (body, camera) reaches its threshold, otherwise
  e_o / (2 thr_o);
- rows 1-3 (no U-Net): 1 when a selected kinematic error reaches its
  threshold, otherwise the mean of e / (2 thr) of the selected errors (the
  thesis' binary score, with ties broken by magnitude);
- ``--strategy mean`` (Table 4.3): the mean of e / (2 thr) of the selected
  errors.

thr is the calibrated threshold of each detector (the 99th percentile of its
scores on the nominal validation trials; the thesis used the maximum on its
training set, which one outlier frame can inflate). Extra rows report the
copy baseline, the motion expectation, its combination with the kinematic
thresholds, and the monitor's own fused score for the task's fusion.

Usage (the documented runs; about 40 min each on two busy cores):

    python benchmarks/motion_tables.py --task bookshelf_place --trials 90 --seed 7 --out runs/bookshelf \
        --epochs 2 --max-pairs 3000 --subset 20 5 10 4
    python benchmarks/motion_tables.py --task handover_r2h --trials 90 --seed 7 --out runs/handover \
        --epochs 2 --max-pairs 3000 --subset 20 5 10 5
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from taskmon.metrics.anomaly import auc_pr, auc_roc
from taskmon.task.loading import resolve_task_path

VARIANTS = {"plain": "OF", "registered": "Registered OF", "masked": "Masked OF",
            "masked_registered": "Masked registered OF"}
COMBOS = [(False, False), (True, False), (False, True), (True, True)]  # (body, camera)


def detectors_for(variants: list[str], epochs: int | None, max_pairs: int | None = None) -> list[dict]:
    network = {"epochs": epochs} if epochs else {}
    extra = {"max_train_pairs": max_pairs} if max_pairs else {}
    specs: list[dict] = [{"type": "camera_residual", "name": "e_c"}, {"type": "body_residual", "name": "e_b"},
                         {"type": "motion_expectation", "name": "motion_expectation"},
                         {"type": "flow_prediction", "name": "of_copy", "config": {"model": "copy", "variant": "masked"}}]
    for v in variants:
        specs.append({"type": "flow_prediction", "name": f"of_{v}",
                      "config": {"variant": v, "network": network, **extra}})
    return specs


def write_task(task: str, out: Path, variants: list[str], epochs: int | None, fusion: str,
               max_pairs: int | None = None) -> Path:
    data = yaml.safe_load(resolve_task_path(task).read_text())
    data["detectors"] = detectors_for(variants, epochs, max_pairs)
    data["fusion"] = {"strategy": fusion}
    path = out / f"{data['task']}_motion.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def subset(data: Path, out: Path, train: int, val: int, nominal: int, per_mode: int) -> Path:
    """A smaller dataset (symbolic links): the first train/val trials, and per outcome the first test trials."""
    from taskmon.trial.layouts import load_trial

    split = json.loads((data / "split.json").read_text())
    by_mode: dict[str, list[str]] = {}
    for name in split["test"]:
        labels = load_trial(data / name).labels
        by_mode.setdefault(labels.outcome_name or "nominal", []).append(name)
    test = [n for mode, names in by_mode.items() for n in names[: nominal if mode == "nominal" else per_mode]]
    chosen = {"train": split["train"][:train], "val": split["val"][:val], "test": test}
    out.mkdir(parents=True, exist_ok=True)
    for names in chosen.values():
        for name in names:
            link = out / name
            if not link.exists():
                link.symlink_to((data / name).resolve())
    (out / "split.json").write_text(json.dumps(chosen, indent=1))
    return out


def sh(cmd: list[str]) -> float:
    print("$", " ".join(cmd), flush=True)
    start = time.perf_counter()
    subprocess.run(cmd, check=True)
    return time.perf_counter() - start


def thresholds(models: Path) -> dict[str, float]:
    out = {}
    for entry in json.loads((models / "models.json").read_text())["detectors"]:
        meta = json.loads((models / entry["dir"] / "detector.json").read_text())
        out[entry["name"]] = float(meta["calibration"]["default"]["threshold"])
    return out


def rows(scores: dict[str, np.ndarray], thr: dict[str, float], variants: list[str], strategy: str) -> list[dict]:
    def norm(name: str) -> np.ndarray:
        return np.nan_to_num(scores[name], nan=0.0) / (2.0 * max(thr[name], 1e-12))

    def over(name: str) -> np.ndarray:
        return np.nan_to_num(scores[name], nan=-np.inf) >= thr[name]

    table = []
    # rows 1-3: kinematic errors only
    for body, camera in [(True, False), (False, True), (True, True)]:
        sel = [n for n, use in (("e_b", body), ("e_c", camera)) if use]
        base = np.mean([norm(n) for n in sel], axis=0)
        s = base if strategy == "mean" else np.where(np.any([over(n) for n in sel], axis=0), 1.0, base)
        table.append({"input": "None", "of": False, "body": body, "camera": camera, "score": s})
    for v in variants:
        name = f"of_{v}"
        for body, camera in COMBOS:
            sel = [n for n, use in (("e_b", body), ("e_c", camera)) if use]
            if strategy == "mean":
                s = np.mean([norm(name)] + [norm(n) for n in sel], axis=0)
            else:
                hit = np.any([over(n) for n in sel], axis=0) if sel else np.zeros(len(norm(name)), bool)
                s = np.where(hit, 1.0, norm(name))
            table.append({"input": VARIANTS[v], "of": True, "body": body, "camera": camera, "score": s})
    extra = [("Copy baseline (masked)", "of_copy"), ("Motion expectation (taskmon)", "motion_expectation")]
    for label, name in extra:
        for body, camera in [(False, False), (True, True)]:
            sel = [n for n, use in (("e_b", body), ("e_c", camera)) if use]
            hit = np.any([over(n) for n in sel], axis=0) if sel else np.zeros(len(norm(name)), bool)
            table.append({"input": label, "of": True, "body": body, "camera": camera,
                          "score": np.where(hit, 1.0, norm(name))})
    both = np.maximum(norm("motion_expectation"), norm("of_masked") if "of_masked" in scores else 0.0)
    hit = over("e_b") | over("e_c")
    table.append({"input": "Motion expectation + masked OF (max)", "of": True, "body": True, "camera": True,
                  "score": np.where(hit, 1.0, both)})
    return table


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="bookshelf_place")
    ap.add_argument("--trials", type=int, default=90)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--data", type=Path, default=None, help="existing simulated dataset (skip simulate)")
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS))
    ap.add_argument("--epochs", type=int, default=None, help="U-Net epochs (default: the detector's)")
    ap.add_argument("--max-pairs", type=int, default=None, help="U-Net training pairs (default: the detector's)")
    ap.add_argument("--fusion", default="binary_threshold")
    ap.add_argument("--strategy", default="binary", choices=["binary", "mean"])
    ap.add_argument("--skip-fit", action="store_true")
    ap.add_argument("--subset", nargs=4, type=int, metavar=("TRAIN", "VAL", "NOMINAL", "PER_MODE"), default=None,
                    help="evaluate on a subset: training / validation trials, nominal test trials, test trials "
                         "per failure mode (the documented runs: 20 5 10 4 for Bookshelf, 20 5 10 5 for Handover)")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    data = args.data or args.out / "data"
    timings = {}
    if not (data / "split.json").exists():
        timings["simulate_s"] = sh([sys.executable, "-m", "taskmon", "simulate", "--task", args.task, "--trials", str(args.trials),
                                    "--seed", str(args.seed), "--out", str(data)])
    if args.subset:
        data = subset(data, args.out / "subset", *args.subset)
    task_file = write_task(args.task, args.out, args.variants, args.epochs, args.fusion, args.max_pairs)
    models, evaluation = args.out / "models", args.out / "eval"
    if not args.skip_fit:
        timings["fit_s"] = sh([sys.executable, "-m", "taskmon", "fit", "--task", str(task_file), "--trials", str(data), "--out", str(models)])
        timings["eval_s"] = sh([sys.executable, "-m", "taskmon", "eval", "--task", str(task_file), "--trials", str(data), "--models",
                                str(models), "--out", str(evaluation), "--quiet"])
    npz = np.load(evaluation / "scores.npz")
    labels = npz["labels"].astype(bool)
    scores = {k.split("/", 1)[1]: npz[k] for k in npz.files if k.startswith("raw/")}
    thr = thresholds(models)
    table = rows(scores, thr, args.variants, args.strategy)
    metrics = json.loads((evaluation / "metrics.json").read_text())
    lines = ["| ID | Prob. U-Net input | OF | Body | Camera | AUC-ROC | AUC-PR |", "|---|---|---|---|---|---|---|"]
    out_rows = []
    for i, row in enumerate(table, 1):
        roc, pr = auc_roc(labels, row["score"]), auc_pr(labels, row["score"])
        out_rows.append({k: v for k, v in row.items() if k != "score"} | {"id": i, "auc_roc": roc, "auc_pr": pr})
        tick = lambda b: "x" if b else ""  # noqa: E731
        lines.append(f"| {i} | {row['input']} | {tick(row['of'])} | {tick(row['body'])} | {tick(row['camera'])} "
                     f"| {roc:.3f} | {pr:.3f} |")
    fused = metrics["fused"]
    lines.append(f"| - | monitor fused ({args.fusion}) | | | | {fused['frame_auc_roc']:.3f} | "
                 f"{fused['frame_auc_pr']:.3f} |")
    per_mode = per_failure_mode(data, evaluation, scores, thr)
    fit_stats = json.loads((models / "models.json").read_text()).get("fit", {})
    result = {"task": args.task, "trials": args.trials, "seed": args.seed, "strategy": args.strategy,
              "rows": out_rows, "fused": {k: fused[k] for k in ("frame_auc_roc", "frame_auc_pr")},
              "per_failure_mode_auc_roc": per_mode, "timings": timings, "fit": fit_stats,
              "n_frames": int(len(labels)), "n_anomalous": int(labels.sum())}
    (args.out / "table.json").write_text(json.dumps(result, indent=1, default=float))
    (args.out / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(json.dumps(per_mode, indent=1))
    return 0


def per_failure_mode(data: Path, evaluation: Path, scores: dict[str, np.ndarray], thr: dict[str, float]) -> dict:
    """AUC-ROC per failure mode: nominal test frames against the frames of trials of that mode."""
    from taskmon.trial.layouts import load_trial

    npz = np.load(evaluation / "scores.npz")
    labels, trial_index = npz["labels"].astype(bool), npz["trial_index"]
    names = [str(n) for n in npz["trial_names"]]
    modes = []
    for name in names:
        trial = load_trial(data / name)
        modes.append(trial.labels.outcome_name or ("nominal" if trial.labels.is_nominal else "failure"))
    modes_arr = np.array(modes)[trial_index]
    out: dict[str, dict[str, float]] = {}
    nominal_frames = modes_arr == "nominal"
    for mode in sorted(set(modes) - {"nominal"}):
        sel = nominal_frames | (modes_arr == mode)
        out[mode] = {name: round(auc_roc(labels[sel], s[sel]), 3) for name, s in scores.items()}
    return out


if __name__ == "__main__":
    sys.exit(main())
