"""Frame-selection ablation of thesis Table 6.2 on simulated pick-and-place failures.

    python benchmarks/video_ablation.py [--data toy|simulator] [--seeds 0 1 2] [--train 96] [--test 64]

Rows (each trained and tested on the same data, mean and spread over seeds):

1. baseline        uniform frames over the whole trial, full frame, start jitter in training
2. action subset   frames only from the task's relevant actions (MoveDestination, Wait, Place)
3. + ROI crop      per-action crops from the task YAML's ROIs
4. + train aug.    variable-frame-rate clips aligned with actions in training
5. + test aug.     mean logits of the plain clip and one clip per action variant
6. single action   one clip per relevant action, labels at the action's end, Eq. 6.1

``--with-random`` adds the random-window augmentation (Table 6.3). Data:
``--data toy`` (default) draws the ARMBench-like toy pick-and-place of
``taskmon_plugins.video.toy`` (deconstruction while carried, open while
placed, clutter outside the ROIs), a fresh dataset per seed.
``--data simulator`` renders ``--task`` (default armbench_pick_place) with
``taskmon.simulator`` at ``--sim-size`` (160x120) once into ``--cache``
(/tmp/taskmon_video_ablation, reused by every seed, row and later run with
the same settings; nominal and each classified mode equally often), splits
it stratified by outcome into ``--train`` / ``--test`` trials, and trains
every row of every seed on that same split. Crops come from the YAML's
per-action ROIs and are resized to ``--size``. The classifier's outputs are
the defect types of the thesis (open, deconstruction; one sigmoid each); slip
and empty grasp are left to the sensor expectations and not simulated
(``--modes`` changes this). Writes a JSON file and prints a Markdown table
(F1 = macro F1 over failure modes; recall and FPR per mode).

Simulator run documented in docs/video.md::

    python benchmarks/video_ablation.py --data simulator --seeds 0 1 2 --train 300 --test 120 \
        --frames 16 --size 48 --width 16 --epochs 20 --patience 5
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from taskmon_plugins.video.clips import PreparedTrial
from taskmon_plugins.video.detector import VideoClassifierDetector

from taskmon.trial.trial import Trial

ROWS: list[tuple[str, dict[str, Any]]] = [
    ("baseline", {"sampling": "uniform", "crop": False, "train_augmentation": None, "test_augmentation": None}),
    ("action subset", {"sampling": "action_subset", "crop": False, "train_augmentation": None,
                       "test_augmentation": None}),
    ("+ ROI crop", {"sampling": "action_subset", "crop": True, "train_augmentation": None,
                    "test_augmentation": None}),
    ("+ train aug. (vfr)", {"sampling": "action_subset", "crop": True, "train_augmentation": "vfr",
                            "test_augmentation": None}),
    ("+ test aug. (vfr)", {"sampling": "action_subset", "crop": True, "train_augmentation": "vfr",
                           "test_augmentation": "vfr"}),
    ("single action", {"sampling": "single_action", "crop": True, "train_augmentation": None,
                       "test_augmentation": None}),
]
RANDOM_ROW = ("+ train + test aug. (random)", {"sampling": "action_subset", "crop": True,
                                               "train_augmentation": "random", "test_augmentation": "random"})


def video_task(task: Any, modes: Sequence[str] | None) -> Any:
    """The task as the classifier sees it: only the failure modes it is asked to recognise.

    The thesis classifies ARMBench's video defects, open and deconstruction, with one binary output
    each. The simulator also produces slip and empty grasp, which the YAML leaves to the sensor
    expectations (their ``signatures`` hold no ``video_classifier``), and multi_pick is not simulated;
    by default the outputs are the simulated modes whose signatures name the video classifier, and
    only nominal trials and trials of those modes are simulated (``--modes`` changes the list).
    """
    from taskmon.simulator import simulated_failures

    simulated = simulated_failures(task)
    if modes:
        unknown = [m for m in modes if m not in simulated]
        if unknown:
            raise SystemExit(f"--modes {unknown}: the simulator produces {simulated} for {task.task}")
        chosen = list(modes)
    else:
        chosen = [m.name for m in task.failure_modes
                  if m.name in simulated and "video_classifier" in (m.signatures or [])]
    return task.model_copy(update={"failure_modes": [m for m in task.failure_modes if m.name in chosen]})


def simulated_split(task: Any, n_train: int, n_test: int, data_seed: int, size: tuple[int, int],
                    fps: float | None, cache: Path) -> tuple[list[Trial], list[Trial]]:
    """Simulate once into ``cache`` (reused by every seed and row, and by later runs with the same
    settings), then split stratified by outcome: the same train and test trials for every seed, so the
    seeds vary the network's initialisation and the clip draws, not the data."""
    from taskmon.simulator import simulate_dataset
    from taskmon.trial.layouts import load_trial

    n = n_train + n_test
    modes = [m.name for m in task.failure_modes]
    meta = {"task": task.task, "n": n, "seed": data_seed, "size": list(size), "fps": fps, "modes": modes,
            "failure_rate": balanced_failure_rate(len(modes))}
    folder = cache / f"{task.task}_{'-'.join(modes)}_n{n}_s{data_seed}_{size[0]}x{size[1]}_fps{fps or 'cam'}"
    stamp = folder / "ablation_dataset.json"
    if not (stamp.exists() and json.loads(stamp.read_text()) == meta):
        start = time.perf_counter()
        summary = simulate_dataset(task, n, seed=data_seed, out=folder, failure_rate=meta["failure_rate"],
                                   size=size, fps=fps, workers=2, force=True)  # a stale or partial cache
        stamp.write_text(json.dumps(meta))
        print(f"simulated {summary['outcomes']} into {folder} in {time.perf_counter() - start:.0f} s", flush=True)
    else:
        print(f"reusing the simulated dataset in {folder}", flush=True)
    trials = [load_trial(p) for p in sorted(folder.glob("trial_*"))]
    by_outcome: dict[int, list[Trial]] = {}
    for t in trials:
        by_outcome.setdefault(int(t.labels.outcome or 0), []).append(t)
    train: list[Trial] = []
    test: list[Trial] = []
    for group in by_outcome.values():
        k = int(round(len(group) * n_train / n))
        train += group[:k]
        test += group[k:]
    return train, test


def balanced_failure_rate(n_modes: int) -> float:
    """Failure rate that makes nominal as frequent as each failure mode (balanced classes)."""
    return n_modes / (n_modes + 1)


def datasets(kind: str, task_name: str | None, seed: int, args: argparse.Namespace) -> tuple[Any, list, list]:
    if kind == "toy":
        from taskmon_plugins.video.toy import toy_dataset, toy_task

        return toy_task(), toy_dataset(args.train, seed=1000 + seed), toy_dataset(args.test, seed=2000 + seed)
    from taskmon.task.loading import load_task

    task = video_task(load_task(task_name or "armbench_pick_place"), args.modes)
    width, height = (int(v) for v in args.sim_size.lower().split("x"))
    train, test = simulated_split(task, args.train, args.test, args.data_seed, (width, height), args.fps,
                                  Path(args.cache))
    return task, train, test


class CachedPreparation:
    """Decode and crop each trial once per crop setting, shared by every row of one seed."""

    def __init__(self) -> None:
        self.cache: dict[tuple[str, bool, int], PreparedTrial] = {}

    def attach(self, detector: VideoClassifierDetector) -> None:
        original = detector.prepare
        key_of = (bool(detector.config["crop"]), int(detector.config["size"]))

        def prepare(trial: Trial) -> PreparedTrial:
            key = (trial.name, *key_of)
            if key not in self.cache:
                self.cache[key] = original(trial)
            return self.cache[key]

        detector.prepare = prepare  # type: ignore[method-assign]


def run_row(task: Any, config: dict[str, Any], train: Sequence[Trial], test: Sequence[Trial],
            cache: CachedPreparation) -> dict[str, Any]:
    detector = VideoClassifierDetector(task, config)
    cache.attach(detector)
    start = time.perf_counter()
    detector.fit(train)
    fit_s = time.perf_counter() - start
    start = time.perf_counter()
    metrics = detector.evaluate(test)["classification"]
    eval_s = time.perf_counter() - start
    result = detector.train_result
    out = {"f1": metrics["f1"], "accuracy": metrics["accuracy"], "failure_f1": metrics["failure"]["f1"],
           "fit_s": fit_s, "eval_s": eval_s, "epochs": len(result.train_loss) if result else 0}
    for name, entry in metrics["per_class"].items():
        out[f"{name}_recall"] = entry["recall"]
        out[f"{name}_fpr"] = entry["fpr"]
    return out


def summarise(runs: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    keys = [k for k in runs[0] if isinstance(runs[0][k], (int, float)) and k != "seed"]
    summary = {}
    for k in keys:
        values = [float(r[k]) for r in runs if np.isfinite(r[k])]
        summary[k] = {"mean": statistics.fmean(values) if values else float("nan"),
                      "std": statistics.pstdev(values) if len(values) > 1 else 0.0}
    return summary


def markdown(results: dict[str, Any], modes: Sequence[str]) -> str:
    head = "| ID | Frames | Crop | Aug. | F1 | " + " | ".join(f"{m} recall | {m} FPR" for m in modes) + \
        " | failure F1 | accuracy | fit s |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for k, (label, row) in enumerate(results["rows"].items(), start=1):
        s = row["summary"]
        cfg = row["config"]
        aug = "+".join(a for a, on in (("train", cfg["train_augmentation"]), ("test", cfg["test_augmentation"]))
                       if on) or "-"
        cells = [str(k), label, "yes" if cfg["crop"] else "-", aug,
                 f"{100 * s['f1']['mean']:.1f} ± {100 * s['f1']['std']:.1f}"]
        for m in modes:
            cells.append(f"{100 * s[f'{m}_recall']['mean']:.1f}")
            cells.append(f"{100 * s[f'{m}_fpr']['mean']:.1f}")
        cells += [f"{100 * s['failure_f1']['mean']:.1f}", f"{100 * s['accuracy']['mean']:.1f}",
                  f"{s['fit_s']['mean']:.0f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--train", type=int, default=96)
    parser.add_argument("--test", type=int, default=64)
    parser.add_argument("--frames", type=int, default=16)
    parser.add_argument("--size", type=int, default=32)
    parser.add_argument("--width", type=int, default=8)
    parser.add_argument("--epochs", type=int, default=12)
    parser.add_argument("--patience", type=int, default=4)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--data", choices=("toy", "simulator"), default="toy")
    parser.add_argument("--task", default=None, help="task for --data simulator (default armbench_pick_place)")
    parser.add_argument("--modes", nargs="*", default=None,
                        help="--data simulator: failure modes to classify (default: simulated modes whose "
                             "signatures name video_classifier; armbench: open, deconstruction)")
    parser.add_argument("--sim-size", default="160x120", help="--data simulator: rendered WIDTHxHEIGHT")
    parser.add_argument("--fps", type=float, default=None, help="--data simulator: frame rate (camera's)")
    parser.add_argument("--data-seed", type=int, default=7, help="--data simulator: dataset seed")
    parser.add_argument("--cache", default="/tmp/taskmon_video_ablation",
                        help="--data simulator: folder the simulated dataset is written to and reused from")
    parser.add_argument("--with-random", action="store_true", help="add the random-window augmentation row")
    parser.add_argument("--rows", type=int, nargs="*", default=None, help="only these row ids (1-based)")
    parser.add_argument("--out", default="video_ablation.json")
    args = parser.parse_args()
    rows = list(ROWS) + ([RANDOM_ROW] if args.with_random else [])
    if args.rows:
        rows = [rows[i - 1] for i in args.rows]
    common = {"n_frames": args.frames, "size": args.size, "width": args.width, "epochs": args.epochs,
              "patience": args.patience, "threads": args.threads, "progress": False, "batch_size": 8}
    runs: dict[str, list[dict[str, Any]]] = {label: [] for label, _ in rows}
    modes: list[str] = []
    cache = CachedPreparation()
    results: dict[str, Any] = {}
    for seed in args.seeds:
        task, train, test = datasets(args.data, args.task, seed, args)
        modes = [m.name for m in sorted(task.failure_modes, key=lambda m: m.class_id)]
        if args.data == "toy":  # a fresh toy dataset per seed (same trial names): prepare it again
            cache = CachedPreparation()
        for label, config in rows:
            result = run_row(task, {**common, **config, "seed": seed}, train, test, cache)
            runs[label].append({"seed": seed, **result})
            print(f"seed {seed} {label:32s} F1 {100 * result['f1']:.1f}  fit {result['fit_s']:.0f} s "
                  f"({result['epochs']} epochs)", flush=True)
            # written after every row: a run cut short on a shared machine keeps what it finished
            results = {"data": args.data, "seeds": args.seeds, "train_trials": args.train,
                       "test_trials": args.test, "modes": modes,
                       "simulator": None if args.data == "toy" else {
                           "task": args.task or "armbench_pick_place", "size": args.sim_size, "fps": args.fps,
                           "data_seed": args.data_seed},
                       "common": common,
                       "rows": {lab: {"config": dict(cfg), "summary": summarise(runs[lab]), "runs": runs[lab]}
                                for lab, cfg in rows if runs[lab]}}
            Path(args.out).write_text(json.dumps(results, indent=1))
    print()
    print(markdown(results, modes))


if __name__ == "__main__":
    main()
