"""HMM detectors vs the motion detectors on simulated Bookshelf and Handover trials (docs/hmm.md).

For each task: ``taskmon simulate`` (160x120, seed 5), a copy of the bundled task YAML whose
``detectors:`` are the ones compared, ``taskmon fit`` and ``taskmon eval``; prints the eval table.

    python benchmarks/hmm_eval_sim.py --out /tmp/hmm_sim [--tasks bookshelf_place handover_r2h handover_h2r]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import yaml

from taskmon.task.loading import resolve_task_path

TRIALS = {"bookshelf_place": 60, "handover_r2h": 40, "handover_h2r": 40}
COMPARED = [
    {"type": "expectations"},
    {"type": "hmm"},
    {"type": "hmm", "name": "hmm_flow", "config": {"signals": ["flow"]}},
    {"type": "hmm", "name": "hmm_sensors", "config": {"signals": ["wrench", "wrench_hp", "gripper", "joint_speed"]}},
    {"type": "predicate_chain"},
    {"type": "camera_residual"},
    {"type": "body_residual"},
]


def run(*args: str) -> str:
    result = subprocess.run([sys.executable, "-m", "taskmon", *args], capture_output=True, text=True)
    if result.returncode != 0:
        raise SystemExit(f"taskmon {' '.join(args)} failed:\n{result.stdout}\n{result.stderr}")
    return result.stdout


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--tasks", nargs="*", default=list(TRIALS))
    parser.add_argument("--seed", default="5")
    parser.add_argument("--trials", type=int, default=None, help="trials per task (default: 60 Bookshelf, 40 handover)")
    args = parser.parse_args()
    for task in args.tasks:
        folder = args.out / task
        folder.mkdir(parents=True, exist_ok=True)
        data = yaml.safe_load(Path(resolve_task_path(task)).read_text())
        detectors = [d for d in COMPARED if not (d.get("name") == "hmm_flow" and task != "bookshelf_place")]
        data["detectors"] = detectors
        copy = folder / f"{task}_hmm_eval.yaml"
        copy.write_text(yaml.safe_dump(data, sort_keys=False))
        trials = folder / "trials"
        if not (trials / "split.json").exists():
            run("simulate", "--task", task, "--trials", str(args.trials or TRIALS.get(task, 40)), "--seed", args.seed,
                "--out", str(trials), "--size", "160x120", "--workers", "1")
        run("fit", "--task", str(copy), "--trials", str(trials), "--out", str(folder / "models"), "--quiet")
        print(f"== {task}")
        print(run("eval", "--task", str(copy), "--trials", str(trials), "--models", str(folder / "models"),
                  "--out", str(folder / "eval"), "--quiet"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
