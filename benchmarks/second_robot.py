"""The second simulated robot on fresh seeds: the bundled tabletop_bin_place YAML with its default detectors.

Issue 16's check for the fixed-base arm watched by a tripod camera: simulate a dataset
(``taskmon simulate``), fit the bundled YAML on its nominal training trials (``taskmon fit``) and
evaluate it on the test split (``taskmon eval``), all through the command line, then print fused
frame AUC-ROC, trial recall and trial FPR (targets: AUC-ROC at least 0.9, recall at least 0.9 at
FPR at most 5 %) and, per failure mode, the frame AUC-ROC and the trials flagged.

    python benchmarks/second_robot.py                          # 60 trials, seed 501, 160x120
    python benchmarks/second_robot.py --seed 502 --seed 503    # several datasets, one line each
    python benchmarks/second_robot.py --trials 80 --size 320x240 --json out.json --keep /tmp/second_robot
    python benchmarks/second_robot.py --seed 511 --heldout-nominal 40   # trial FPR on 40 more nominal trials

With several seeds it also prints recall and FPR pooled over the datasets (a 60-trial dataset at
failure rate 0.5 has only 7 or 8 nominal test trials, so one false alarm is 13 % on its own).

The YAML was designed on seeds 1000-1059 (nominal signal ranges, ``video=False``) and on datasets
with seeds 11 and 12; report numbers from other seeds. About 5 minutes per 60-trial dataset at
160x120 on two busy cores (fitting motion_expectation dominates).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

TASK = "tabletop_bin_place"


def taskmon(*args: str) -> str:
    result = subprocess.run([sys.executable, "-m", "taskmon", "-q", *args], capture_output=True, text=True)
    if result.returncode != 0:
        raise SystemExit(f"taskmon {' '.join(args)} failed ({result.returncode}):\n{result.stderr}")
    return result.stdout


def run(task: str, n: int, seed: int, size: str, rate: float, work: Path, heldout_nominal: int = 0
        ) -> dict[str, object]:
    data, models, metrics = work / f"data_{seed}", work / f"models_{seed}", work / f"eval_{seed}"
    taskmon("simulate", "--task", task, "--trials", str(n), "--seed", str(seed), "--size", size,
            "--failure-rate", str(rate), "--out", str(data), "--force")
    taskmon("fit", "--task", task, "--trials", str(data), "--out", str(models), "--force", "--quiet")
    taskmon("eval", "--task", task, "--trials", str(data), "--models", str(models), "--out", str(metrics),
            "--quiet")
    result = json.loads((metrics / "metrics.json").read_text())
    fused = result["fused"]
    out: dict[str, object] = {"task": task, "trials": n, "seed": seed, "size": size,
                              "test_trials": result["n_trials"], "failed_trials": result["n_failed_trials"],
                              "frame_auc_roc": fused["frame_auc_roc"], "recall": fused["recall"],
                              "fpr": fused["fpr"], "per_mode": fused.get("per_failure_mode", {}),
                              "detected_failed": round(fused["recall"] * result["n_failed_trials"]),
                              "false_alarms": round(fused["fpr"] * (result["n_trials"] - result["n_failed_trials"])),
                              "named_right": fused["identification"]["symbolic"]["accuracy"],
                              "detectors": {k: v.get("frame_auc_roc") for k, v in result.items()
                                            if isinstance(v, dict) and "frame_auc_roc" in v and k != "fused"}}
    if heldout_nominal:  # the test split's 7-8 nominal trials cannot tell 5 % from 12 %: N more of another seed
        from init_vs_bundled import heldout_fpr, simulate_heldout

        heldout = simulate_heldout(task, heldout_nominal, seed, size, work / f"heldout_nominal_{seed}")
        out.update(heldout_fpr(task, models, heldout, work / f"heldout_eval_{seed}"))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default=TASK, help="the task YAML or bundled name (default tabletop_bin_place)")
    parser.add_argument("--trials", type=int, default=60)
    parser.add_argument("--seed", type=int, action="append", default=None, help="dataset seed (repeatable)")
    parser.add_argument("--size", default="160x120")
    parser.add_argument("--failure-rate", type=float, default=0.5, help="share of failed trials (default 0.5)")
    parser.add_argument("--heldout-nominal", type=int, default=0, metavar="N",
                        help="also evaluate on N nominal trials of another seed (trial FPR with more trials)")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    parser.add_argument("--keep", type=Path, default=None, help="work in this folder and keep it")
    args = parser.parse_args()
    if args.heldout_nominal < 0:
        parser.error(f"--heldout-nominal must be 0 or more, got {args.heldout_nominal}")
    seeds = args.seed or [501]
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for seed in seeds:
            results.append(run(args.task, args.trials, seed, args.size, args.failure_rate, work, args.heldout_nominal))
    ok = True
    print(f"{'seed':>6}{'test':>6}{'failed':>8}{'AUC-ROC':>9}{'recall':>8}{'FPR':>7}  per failure mode (frame AUC-ROC)")
    for r in results:
        modes = r["per_mode"]
        shown = ", ".join(f"{m} {v['frame_auc_roc']:.3f}" if isinstance(v, dict) and "frame_auc_roc" in v
                          else f"{m}" for m, v in modes.items())  # type: ignore[union-attr]
        print(f"{r['seed']:>6}{r['test_trials']:>6}{r['failed_trials']:>8}{r['frame_auc_roc']:9.3f}"
              f"{r['recall']:8.3f}{r['fpr']:7.3f}  {shown}")
        fpr = r.get("heldout_fpr", r["fpr"])  # the held-out rate when measured
        good = r["frame_auc_roc"] >= 0.9 and r["recall"] >= 0.9 and fpr <= 0.05  # type: ignore[operator]
        ok &= good
        print(f"{'':>6}  detectors' frame AUC-ROC: "
              + ", ".join(f"{k} {v:.3f}" for k, v in r["detectors"].items() if v is not None)  # type: ignore[union-attr]
              + f"; failure mode named right in {r['named_right']:.0%} of the detected failed trials"
              + (f"; held-out nominal flagged {r['heldout_alarmed']}/{r['heldout_trials']} (95% bound "
                 f"{r['heldout_fpr_upper_95']:.3f})" if "heldout_trials" in r else "")
              + f"  {'ok' if good else 'NOT within target'}")
    if len(results) > 1:  # trial rates over every dataset: a handful of nominal test trials per dataset is coarse
        failed = sum(int(r["failed_trials"]) for r in results)  # type: ignore[call-overload]
        nominal = sum(int(r["test_trials"]) for r in results) - failed  # type: ignore[call-overload]
        detected = sum(int(r["detected_failed"]) for r in results)  # type: ignore[call-overload]
        alarms = sum(int(r["false_alarms"]) for r in results)  # type: ignore[call-overload]
        print(f"pooled over {len(results)} datasets: recall {detected}/{failed} = {detected / max(failed, 1):.3f}, "
              f"FPR {alarms}/{nominal} = {alarms / max(nominal, 1):.3f}, "
              + (f"held-out FPR {sum(int(r['heldout_alarmed']) for r in results)}/"  # type: ignore[call-overload]
                 f"{sum(int(r['heldout_trials']) for r in results)}, " if "heldout_trials" in results[0] else "")  # type: ignore[call-overload]
              + f"mean frame AUC-ROC "
              f"{sum(float(r['frame_auc_roc']) for r in results) / len(results):.3f}")  # type: ignore[arg-type]
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
