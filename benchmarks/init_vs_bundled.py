"""A new user's task YAML from ``taskmon init`` against the hand-written bundled one, on the same data.

For each task: simulate a dataset (``taskmon simulate``), draft a task YAML from its nominal
training trials (``taskmon init``, no hand edits), then fit and evaluate both the draft and the
bundled YAML on the same dataset through the command line, and print fused frame AUC-ROC, trial
recall and trial FPR of each and the AUC difference (issue 16: within 0.05, draft FPR at most 5 %).

    python benchmarks/init_vs_bundled.py                       # bookshelf_place, 60 trials, seed 101
    python benchmarks/init_vs_bundled.py --task tabletop_bin_place   # the second robot (fixed arm, tripod camera)
    python benchmarks/init_vs_bundled.py --task bookshelf_place --task tabletop_bin_place --seed 7
    python benchmarks/init_vs_bundled.py --task bookshelf_place --trials 80 --seed 7 --size 320x240
    python benchmarks/init_vs_bundled.py --json out.json --keep /tmp/init_vs_bundled
    python benchmarks/init_vs_bundled.py --task tabletop_bin_place --seed 602 --heldout-nominal 60

``--labelled-share S`` moves that share of each failure mode's test trials into the ``val`` split (as
``benchmarks/identification.py`` does): the user who has labelled a few failures. ``init`` then drafts a
failure mode per outcome from them (with ``persists`` from the labels), and both YAMLs' ``fit`` learns an
identifier from them; both are evaluated on the smaller test split.

``--heldout-nominal N`` also simulates N nominal trials (another seed) that neither YAML was fitted on and
evaluates both YAMLs' models on them: a test split holds only a handful of nominal trials (8 of 60), too few to
tell a 5 % trial FPR from 12 %; the held-out rate comes with its 95 % upper bound.

The trials of one run are shared by both YAMLs, so the difference is the YAML's. Any task with a simulator
scenario works (``taskmon simulate --task`` decides). About 5 minutes per task for 60 trials at 160x120 on
two busy cores (motion_expectation dominates).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path


def taskmon(*args: str) -> str:
    result = subprocess.run([sys.executable, "-m", "taskmon", "-q", *args], capture_output=True, text=True)
    if result.returncode != 0:
        raise SystemExit(f"taskmon {' '.join(args)} failed ({result.returncode}):\n{result.stderr}")
    return result.stdout


def fused(metrics_dir: Path) -> dict[str, float]:
    data = json.loads((metrics_dir / "metrics.json").read_text())
    entry = data["fused"]
    return {"frame_auc_roc": entry["frame_auc_roc"], "recall": entry["recall"], "fpr": entry["fpr"],
            "test_trials": data["n_trials"], "failed_trials": data["n_failed_trials"]}


def heldout_fpr(yaml: str, models: Path, heldout: Path, out: Path) -> dict[str, float]:
    """Trial FPR of fitted models on nominal-only trials, with its 95 % upper bound."""
    from taskmon.detectors.score import fpr_upper_bound

    taskmon("eval", "--task", yaml, "--trials", str(heldout), "--models", str(models), "--out", str(out), "--quiet")
    data = json.loads((out / "metrics.json").read_text())
    n, fpr = data["n_trials"], data["fused"]["fpr"]
    alarmed = round(fpr * n)
    return {"heldout_trials": n, "heldout_alarmed": alarmed, "heldout_fpr": fpr,
            "heldout_fpr_upper_95": fpr_upper_bound(alarmed, n)}


def simulate_heldout(task: str, n: int, seed: int, size: str, out: Path) -> Path:
    """N nominal trials of another seed (seed + 10000), every one held out (no split.json)."""
    taskmon("simulate", "--task", task, "--trials", str(n), "--seed", str(seed + 10_000), "--size", size,
            "--failure-rate", "0", "--out", str(out), "--force")
    (out / "split.json").unlink(missing_ok=True)
    return out


def run_task(task: str, n: int, seed: int, size: str, work: Path, heldout_nominal: int = 0,
             labelled_share: float = 0.0) -> dict[str, object]:
    data = work / f"{task}_data"
    taskmon("simulate", "--task", task, "--trials", str(n), "--seed", str(seed), "--size", size,
            "--out", str(data), "--force")
    if labelled_share:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from identification import label_failures_for_fit

        (data.parent / "labelled_failures.json").unlink(missing_ok=True)  # its marker: shared by the tasks here
        label_failures_for_fit(data, labelled_share, seed)
    draft = work / f"{task}_draft.yaml"
    taskmon("init", "--trials", str(data), "--task-name", f"{task}_draft", "--out", str(draft), "--force")
    taskmon("validate", str(draft), "--trials", str(data))
    out: dict[str, object] = {"task": task, "trials": n, "seed": seed, "size": size, "labelled_share": labelled_share}
    heldout = work / f"{task}_heldout_nominal"
    if heldout_nominal:
        simulate_heldout(task, heldout_nominal, seed, size, heldout)
    for label, yaml in (("bundled", task), ("draft", str(draft))):
        models, metrics = work / f"{task}_{label}_models", work / f"{task}_{label}_eval"
        taskmon("fit", "--task", yaml, "--trials", str(data), "--out", str(models), "--force", "--quiet")
        taskmon("eval", "--task", yaml, "--trials", str(data), "--models", str(models), "--out", str(metrics),
                "--quiet")
        out[label] = fused(metrics)
        if heldout_nominal:
            out[label].update(heldout_fpr(yaml, models, heldout, work / f"{task}_{label}_heldout_eval"))  # type: ignore[union-attr]
    out["auc_difference"] = out["draft"]["frame_auc_roc"] - out["bundled"]["frame_auc_roc"]  # type: ignore[index]
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", action="append", default=None, help="simulated task (repeatable)")
    parser.add_argument("--trials", type=int, default=60)
    parser.add_argument("--seed", type=int, default=101)
    parser.add_argument("--size", default="160x120")
    parser.add_argument("--heldout-nominal", type=int, default=0, metavar="N",
                        help="also evaluate both on N nominal trials of another seed (trial FPR with more trials)")
    parser.add_argument("--labelled-share", type=float, default=0.0, metavar="S",
                        help="move this share of each mode's failed test trials into val (labelled failures)")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    parser.add_argument("--keep", type=Path, default=None, help="work in this folder and keep it")
    args = parser.parse_args()
    tasks = args.task or ["bookshelf_place"]
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for task in tasks:
            results.append(run_task(task, args.trials, args.seed, args.size, work, args.heldout_nominal,
                                    args.labelled_share))
    print(f"{'task':<22}{'yaml':<9}{'AUC-ROC':>8}{'recall':>8}{'FPR':>7}{'held-out FPR (95% bound)':>28}")
    ok = True
    for r in results:
        for label in ("bundled", "draft"):
            m = r[label]
            held = (f"{m['heldout_alarmed']}/{m['heldout_trials']} ({m['heldout_fpr_upper_95']:.3f})"
                    if "heldout_trials" in m else "-")
            print(f"{r['task']:<22}{label:<9}{m['frame_auc_roc']:8.3f}{m['recall']:8.3f}{m['fpr']:7.3f}{held:>28}")
        draft_fpr = r["draft"].get("heldout_fpr", r["draft"]["fpr"])  # the held-out rate when measured
        good = r["auc_difference"] >= -0.05 and draft_fpr <= 0.05
        ok &= good
        print(f"{'':<22}{'draft - bundled AUC':<24}{r['auc_difference']:+.3f}  {'ok' if good else 'NOT within target'}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
