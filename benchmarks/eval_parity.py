"""Parity check for refactors: simulate -> fit -> eval on every simulated bundled task, metrics to one JSON.

Run it on two checkouts (before and after a change) with the same seed and
compare the two JSON files: a behaviour-preserving refactor gives the same
numbers, and a deliberate change shows by how much it moved each one.

    python benchmarks/eval_parity.py --out runs/parity_new
    python benchmarks/eval_parity.py --compare runs/parity_old/parity.json runs/parity_new/parity.json

Each task runs its YAML's detectors (``expectations`` + ``motion_expectation``
on bookshelf and the handovers, ``expectations`` on pick-and-place), and
``hmm`` is fitted as an extra detector on pick-and-place so the HMM's frame
loop is covered. About 6 minutes on two cores with the defaults.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

TASKS = {"bookshelf_place": None, "handover_r2h": None, "handover_h2r": None,
         "armbench_pick_place": "expectations,hmm"}
KEYS = ("frame_auc_roc", "frame_auc_pr", "precision", "recall", "f1", "fpr", "detection_delay_median_s")


def taskmon(*args: str) -> None:
    cmd = [sys.executable, "-m", "taskmon", *args]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"failed ({done.returncode}): {' '.join(cmd)}\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")


def run(out: Path, trials: int, seed: int, size: str) -> dict:
    result: dict = {}
    for task, detectors in TASKS.items():
        root = out / task
        data, models, evaluation = root / "data", root / "models", root / "eval"
        if not (data / "split.json").exists():
            taskmon("simulate", "--task", task, "--trials", str(trials), "--seed", str(seed), "--size", size,
                    "--out", str(data))
        if not (models / "models.json").exists():
            taskmon("fit", "--task", task, "--trials", str(data), "--out", str(models), "--quiet",
                    *(["--detectors", detectors] if detectors else []))
        taskmon("eval", "--task", task, "--trials", str(data), "--models", str(models), "--out", str(evaluation),
                "--quiet")
        metrics = json.loads((evaluation / "metrics.json").read_text())
        result[task] = {name: {k: metrics[name].get(k) for k in KEYS} for name in [*metrics["detectors"], "fused"]}
        print(task, json.dumps(result[task]["fused"]), flush=True)
    (out / "parity.json").write_text(json.dumps(result, indent=1))
    return result


def compare(old_path: Path, new_path: Path) -> int:
    old, new = json.loads(old_path.read_text()), json.loads(new_path.read_text())
    changed = 0
    for task in old:
        for name in old[task]:
            for key in KEYS:
                a, b = old[task][name].get(key), new.get(task, {}).get(name, {}).get(key)
                same = (a == b) or (isinstance(a, float) and isinstance(b, float) and math.isclose(a, b, abs_tol=1e-9))
                if not same:
                    changed += 1
                    print(f"{task:22s} {name:20s} {key:26s} {a} -> {b}")
    print(f"{changed} values changed")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("runs/parity"))
    parser.add_argument("--trials", type=int, default=40)
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--size", default="160x120")
    parser.add_argument("--compare", nargs=2, type=Path, metavar=("OLD", "NEW"))
    args = parser.parse_args()
    if args.compare:
        return compare(*args.compare)
    args.out.mkdir(parents=True, exist_ok=True)
    run(args.out, args.trials, args.seed, args.size)
    return 0


if __name__ == "__main__":
    sys.exit(main())
