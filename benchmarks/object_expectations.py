"""Object expectations on pick-and-place: is an item put down beside its container caught, and at what cost?

Two measurements on seeds not used by the tests or while designing:

1. ``taskmon simulate --task armbench_pick_place`` (``--trials``, default 48), then ``fit`` and ``eval``
   twice on the same data: with the bundled YAML, and with a baseline copy of it without its object
   expectations (every ``object:`` expectation removed, and its name from the signatures). Printed:
   trial recall and FPR of the fused verdict, per-failure-mode trial recall (a trial is caught when its
   verdict is not nominal) and per-failure-mode frame AUC-ROC, side by side.
2. ``--direct`` placed_beside and ``--direct`` nominal trials simulated without video (fast) and monitored
   with the bundled YAML's expectations detector (``monitor_trial``): the new failure's trial recall, the
   nominal trials' false alarms, and which failure mode the report names.

    python benchmarks/object_expectations.py --out runs/objects   # 15-20 min on two shared cores (simulate: most)
    python benchmarks/object_expectations.py --out runs/objects --trials 40 --direct 30

Results go to ``OUT/object_expectations.json``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml
from taskmon_plugins.expectations import ExpectationDetector

from taskmon.common import Verdict
from taskmon.monitor.offline import monitor_trial
from taskmon.simulator.dataset import simulate_trial, trial_rng
from taskmon.task.loading import load_task, task_path
from taskmon.trial import load_trial

TASK = "armbench_pick_place"
NEW = "placed_beside"


def taskmon(*args: str) -> None:
    cmd = [sys.executable, "-m", "taskmon", *args]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"failed ({done.returncode}): {' '.join(cmd)}\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")


def baseline_yaml(out: Path) -> Path:
    """The bundled YAML without its object expectations (and without their names in the signatures)."""
    source = task_path(load_task(TASK))
    data = yaml.safe_load(Path(source).read_text())
    removed = set()
    for action in data["actions"]:
        keep = []
        for e in action.get("expectations", []):
            (removed.add(e["name"]) if "object" in e else keep.append(e))
        action["expectations"] = keep
    for mode in data["failure_modes"]:
        mode["signatures"] = [s for s in mode.get("signatures", []) if s not in removed]
    path = out / "baseline" / f"{TASK}.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def per_mode_recall(data: Path, evaluation: Path) -> dict[str, dict[str, float]]:
    """Per labelled outcome: trials and the fraction whose fused score reached the alarm level (>= 1)."""
    scores = np.load(evaluation / "scores.npz", allow_pickle=True)
    fused, index, names = scores["normalised/fused"], scores["trial_index"], scores["trial_names"]
    out: dict[str, list[bool]] = {}
    for i, name in enumerate(names):
        outcome = load_trial(data / str(name)).labels.outcome_name or "nominal"
        values = fused[index == i]
        out.setdefault(outcome, []).append(bool(np.nan_to_num(values, nan=-np.inf).max(initial=-np.inf) >= 1.0))
    return {k: {"trials": len(v), "flagged": float(np.mean(v))} for k, v in sorted(out.items())}


def measure_cli(out: Path, trials: int, seed: int, failure_rate: float) -> dict:
    data = out / "data"
    if not (data / "split.json").exists():
        taskmon("simulate", "--task", TASK, "--trials", str(trials), "--seed", str(seed), "--failure-rate",
                str(failure_rate), "--out", str(data))
    result = {}
    for label, task in (("baseline", str(baseline_yaml(out))), ("objects", TASK)):
        models, evaluation = out / label / "models", out / label / "eval"
        if not (models / "models.json").exists():
            taskmon("fit", "--task", task, "--trials", str(data), "--out", str(models), "--quiet")
        taskmon("eval", "--task", task, "--trials", str(data), "--models", str(models), "--out", str(evaluation),
                "--quiet")
        fused = json.loads((evaluation / "metrics.json").read_text())["fused"]
        result[label] = {"recall": fused["recall"], "fpr": fused["fpr"], "frame_auc_roc": fused["frame_auc_roc"],
                         "frame_auc_roc_per_mode": {m: v["frame_auc_roc"]
                                                    for m, v in fused["per_failure_mode"].items()},
                         "trial_recall_per_mode": per_mode_recall(data, evaluation),
                         "named_right": fused["identification"]["symbolic"]}
    return result


def measure_direct(n: int, seed: int) -> dict:
    task = load_task(TASK)
    detector = ExpectationDetector(task)
    result: dict = {}
    for outcome in (NEW, None):
        flagged, named = 0, {}
        for i in range(n):
            trial = simulate_trial(task, trial_rng(seed, i), outcome, video=False)
            report = monitor_trial(task, [detector], trial)
            failed = report.verdict not in (Verdict.NOMINAL, Verdict.UNMONITORED)
            flagged += int(failed)
            named[report.verdict] = named.get(report.verdict, 0) + 1
        result[outcome or "nominal"] = {"trials": n, "flagged": flagged, "rate": flagged / n, "verdicts": named}
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--trials", type=int, default=48)
    parser.add_argument("--failure-rate", type=float, default=0.6)
    parser.add_argument("--seed", type=int, default=9100)
    parser.add_argument("--direct", type=int, default=40, help="placed_beside and nominal trials of part 2")
    parser.add_argument("--direct-seed", type=int, default=9200)
    parser.add_argument("--skip-cli", action="store_true")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    result: dict = {"seed": args.seed, "trials": args.trials, "direct_seed": args.direct_seed}
    if not args.skip_cli:
        result["cli"] = cli = measure_cli(args.out, args.trials, args.seed, args.failure_rate)
        modes = sorted(set(cli["baseline"]["trial_recall_per_mode"]) | set(cli["objects"]["trial_recall_per_mode"]))
        print(f"{'outcome':16s} {'trials':>6s} {'flagged base':>12s} {'flagged obj':>12s} {'AUC base':>9s} "
              f"{'AUC obj':>8s}")
        for m in modes:
            b, o = cli["baseline"], cli["objects"]
            rb, ro = b["trial_recall_per_mode"].get(m, {}), o["trial_recall_per_mode"].get(m, {})
            ab, ao = b["frame_auc_roc_per_mode"].get(m), o["frame_auc_roc_per_mode"].get(m)
            print(f"{m:16s} {ro.get('trials', 0):6d} {rb.get('flagged', float('nan')):12.2f} "
                  f"{ro.get('flagged', float('nan')):12.2f} {ab if ab is None else round(ab, 3)!s:>9s} "
                  f"{ao if ao is None else round(ao, 3)!s:>8s}")
        for label in ("baseline", "objects"):
            r = cli[label]
            print(f"{label}: trial recall {r['recall']:.3f}, trial FPR {r['fpr']:.3f}, "
                  f"frame AUC-ROC {r['frame_auc_roc']:.3f}")
    if args.direct:
        result["direct"] = direct = measure_direct(args.direct, args.direct_seed)
        for outcome, r in direct.items():
            print(f"direct {outcome}: {r['flagged']}/{r['trials']} flagged; verdicts {r['verdicts']}")
    (args.out / "object_expectations.json").write_text(json.dumps(result, indent=1, default=str))


if __name__ == "__main__":
    main()
