"""Frame AUC of the motion detectors with TV-L1 flow against DIS flow, on the same data.

The thesis computes its flow with TV-L1; taskmon defaults to DIS because TV-L1
does not fit the online budget. This measures what the swap costs in
detection quality, and what it buys in speed:

* For each flow method (``--methods``, default ``dis,tvl1``) a copy of the
  task YAML is written whose ``detectors:`` are only ``--detectors`` (default
  ``motion_expectation,camera_residual``) and whose top-level ``features:``
  sets ``flow: {method: <m>}`` (plus ``width`` on every motion feature when
  ``--width`` is given, the same for all methods so the comparison stays
  fair). Everything else in the task is unchanged.
* The real CLI runs on each copy, with the same Python as this script:
  ``taskmon fit --task COPY --trials DATA --out OUT/<m>/models`` then
  ``taskmon eval --task COPY --trials DATA --models ... --out OUT/<m>/eval``
  (test split of split.json). Frame AUC-ROC / AUC-PR per detector come from
  eval's metrics.json, fit and calibration seconds from models.json.
* Flow speed: every method on the same ``--timing-frames`` consecutive frame
  pairs of one test trial, in this process (median ms per frame pair, wall
  clock and CPU time, and the ratio to the first method), before any fit
  runs, so a slow method can be judged before committing the time.

Writes ``OUT/flow_method_auc.json`` and ``OUT/flow_method_auc.md`` (differences
are each method minus the first one). ``--subset train=8,val=4,test=16``
runs on a reduced copy (a new folder under OUT with a new split.json that
takes the first N trials of each split, trial folders symlinked; the source
dataset is never modified); ``--eval-trials DIR`` then evaluates the same
fits on DIR's test split (with ``--reuse``: no refit; written as
``OUT/flow_method_auc_eval_on_<folder>.*``). ``--timing-only`` stops after
the speed measurement. TV-L1 needs ``cv2.optflow`` (opencv-contrib), which
conflicts with opencv-python-headless, so it runs in its own venv (the
script stops with a message when tvl1 is asked for and cv2.optflow is
missing). Run documented in docs/motion.md::

    python3 -m venv /tmp/venv_tvl1
    /tmp/venv_tvl1/bin/pip install -c constraints/cpu.txt -e ".[dev]"
    /tmp/venv_tvl1/bin/pip uninstall -y opencv-python-headless
    /tmp/venv_tvl1/bin/pip install opencv-contrib-python-headless==5.1.0.95
    taskmon simulate --task bookshelf_place --trials 56 --seed 11 --out /tmp/fresh/data
    nice -n 10 /tmp/venv_tvl1/bin/python benchmarks/flow_method_auc.py --task bookshelf_place \\
        --trials /tmp/fresh/data --out /tmp/flow_auc --width 160 --subset train=8,val=4,test=16
    nice -n 10 /tmp/venv_tvl1/bin/python benchmarks/flow_method_auc.py --task bookshelf_place \\
        --trials /tmp/fresh/data --out /tmp/flow_auc --width 160 --subset train=8,val=4,test=16 \\
        --eval-trials /tmp/fresh/data --reuse
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import yaml

MOTION_FEATURES_WITH_WIDTH = ("flow", "body", "expected_camera_motion")


def fail(message: str) -> None:
    print(f"flow_method_auc: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def check_methods(methods: list[str]) -> None:
    import cv2
    from taskmon_plugins.motion.flow import tvl1_available

    unknown = [m for m in methods if m not in ("dis", "farneback", "tvl1")]
    if unknown:
        fail(f"--methods: unknown flow method(s) {', '.join(unknown)} (dis, farneback, tvl1)")
    if "tvl1" in methods and not tvl1_available():
        fail(f"tvl1 needs cv2.optflow.DualTVL1OpticalFlow_create, which this OpenCV ({cv2.__version__} at "
             f"{Path(cv2.__file__).parent}) lacks: run with a Python whose OpenCV is "
             "opencv-contrib-python-headless (see this script's docstring for the venv)")


def task_copy(task_arg: str, detectors: list[str], method: str, width: int | None, out: Path) -> Path:
    """The task YAML with only ``detectors`` and ``features.flow.method`` = ``method``."""
    from taskmon.task.loading import resolve_task_path

    data = yaml.safe_load(resolve_task_path(task_arg).read_text())
    data["detectors"] = [{"type": name} for name in detectors]
    features: dict[str, Any] = dict(data.get("features") or {})
    features["flow"] = {**(features.get("flow") or {}), "method": method}
    if width is not None:
        for name in MOTION_FEATURES_WITH_WIDTH:
            features[name] = {**(features.get(name) or {}), "width": width}
    data["features"] = features
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


def subset_dataset(source: Path, spec: str, out: Path) -> Path:
    """A new dataset folder taking the first N trials of each split (symlinks; ``source`` is untouched)."""
    split = json.loads((source / "split.json").read_text())
    counts = {}
    for part in spec.split(","):
        name, _, n = part.partition("=")
        if name not in split or not n.isdigit():
            fail(f"--subset: {part!r} is not SPLIT=N with SPLIT one of {', '.join(split)}")
        counts[name] = int(n)
    chosen = {name: trials[:counts.get(name, len(trials))] for name, trials in split.items()}
    out.mkdir(parents=True, exist_ok=True)
    for trials in chosen.values():
        for trial in trials:
            link = out / trial
            if not link.exists():
                link.symlink_to((source / trial).resolve(), target_is_directory=True)
    (out / "split.json").write_text(json.dumps(chosen, indent=1))
    return out


def time_flow(data: Path, methods: list[str], width: int | None, n_pairs: int) -> dict[str, Any]:
    """Median ms per frame pair of each method on the same consecutive frames of the first test trial."""
    import cv2
    from taskmon_plugins.motion.features import DEFAULT_WIDTH
    from taskmon_plugins.motion.flow import FlowConfig, FlowEngine, prepare

    from taskmon.trial.layouts import find_trials, load_trial, read_split

    split = read_split(data)
    trial_path = find_trials(data, "test" if split and "test" in split else None)[0]
    trial = load_trial(trial_path)
    from taskmon.observation import observations_from_trial

    frames = [o.frame for o in observations_from_trial(trial, stop=n_pairs + 1) if o.frame is not None]
    out: dict[str, Any] = {"trial": trial_path.name, "pairs": len(frames) - 1,
                           "frame_size": list(frames[0].shape[:2][::-1]), "cv2_threads": cv2.getNumThreads(),
                           "methods": {}}
    for method in methods:
        working = DEFAULT_WIDTH if width is None else width
        config = FlowConfig.from_mapping({"width": working, "method": method})
        engine = FlowEngine(config)
        grey = [prepare(f, config) for f in frames]
        engine(grey[1], grey[0])  # warm-up (allocations, thread pool)
        wall, cpu = [], []
        for i in range(1, len(grey)):
            w0, c0 = time.perf_counter(), time.process_time()
            engine(grey[i], grey[i - 1])
            wall.append(1000 * (time.perf_counter() - w0))
            cpu.append(1000 * (time.process_time() - c0))
        out["methods"][method] = {"working_size": list(grey[0].shape[::-1]), "config": repr(config),
                                  "median_ms": statistics.median(wall),
                                  "median_cpu_ms": statistics.median(cpu)}
        print(f"  {method}: {statistics.median(wall):.1f} ms/frame wall, {statistics.median(cpu):.1f} ms CPU "
              f"at {grey[0].shape[1]}x{grey[0].shape[0]}", flush=True)
    base = out["methods"][methods[0]]
    for method in methods:
        m = out["methods"][method]
        m["ratio_to_" + methods[0]] = m["median_ms"] / base["median_ms"]
        m["cpu_ratio_to_" + methods[0]] = m["median_cpu_ms"] / base["median_cpu_ms"]
    return out


def run_cli(args: list[str], log: Path) -> float:
    """One taskmon sub-command with this Python; seconds of wall clock. The log keeps its output."""
    start = time.perf_counter()
    with log.open("w") as handle:
        done = subprocess.run([sys.executable, "-m", "taskmon", *args], stdout=handle,
                              stderr=subprocess.STDOUT,
                              env={**os.environ, "PYTHONUNBUFFERED": "1"})
    if done.returncode != 0:
        tail = "".join(log.read_text().splitlines(keepends=True)[-20:])
        fail(f"taskmon {args[0]} failed (exit {done.returncode}), see {log}:\n{tail}")
    return time.perf_counter() - start


def run_method(task_arg: str, data: Path, eval_data: Path, eval_name: str, detectors: list[str], method: str,
               width: int | None, out: Path, reuse: bool) -> dict[str, Any]:
    folder = out / method
    task = task_copy(task_arg, detectors, method, width, folder / "task.yaml")
    models, evaluation = folder / "models", folder / eval_name
    # wall clock of each CLI run, kept beside the fits so a --reuse run still reports it
    times_file = folder / "cli_seconds.json"
    kept = json.loads(times_file.read_text()) if times_file.exists() else {}
    times: dict[str, float | None] = {"fit_wall_s": kept.get("fit"), "eval_wall_s": kept.get(eval_name)}
    if not (reuse and (models / "models.json").exists()):
        print(f"[{method}] taskmon fit ...", flush=True)
        kept["fit"] = run_cli(["fit", "--task", str(task), "--trials", str(data), "--out", str(models),
                               "--quiet"], folder / "fit.log")
        times["fit_wall_s"] = kept["fit"]
    if not (reuse and (evaluation / "metrics.json").exists()):
        print(f"[{method}] taskmon eval ...", flush=True)
        kept[eval_name] = run_cli(["eval", "--task", str(task), "--trials", str(eval_data), "--models",
                                   str(models), "--out", str(evaluation), "--quiet"],
                                  folder / f"{eval_name}.log")
        times["eval_wall_s"] = kept[eval_name]
    times_file.write_text(json.dumps(kept, indent=1))
    fitted = json.loads((models / "models.json").read_text())["fit"]
    metrics = json.loads((evaluation / "metrics.json").read_text())
    result: dict[str, Any] = {"task_copy": str(task), **times, "fit_total_s": fitted.get("total_s"),
                              "n_test_trials": metrics.get("n_trials"), "n_frames": metrics.get("n_frames"),
                              "n_anomalous_frames": metrics.get("n_anomalous_frames"), "detectors": {}}
    for name in [*detectors, "fused"]:
        scores = metrics.get(name, {})
        stats = fitted.get("detectors", {}).get(name, {})
        result["detectors"][name] = {"frame_auc_roc": scores.get("frame_auc_roc"),
                                     "frame_auc_pr": scores.get("frame_auc_pr"),
                                     "f1": scores.get("f1"), "fpr": scores.get("fpr"),
                                     "fit_s": stats.get("fit_s"), "calibrate_s": stats.get("calibrate_s"),
                                     "per_failure_mode": {mode: values.get("frame_auc_roc") for mode, values
                                                          in (scores.get("per_failure_mode") or {}).items()}}
    return result


def fmt(value: float | None, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def markdown(report: dict[str, Any]) -> str:
    methods, base = report["methods"], report["methods"][0]
    others = methods[1:]
    head = ["detector"] + [f"AUC-ROC {m}" for m in methods] + [f"{m} - {base}" for m in others]
    head += [f"AUC-PR {m}" for m in methods] + [f"{m} - {base}" for m in others]
    head += [f"fit + calib. s {m}" for m in methods]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    runs = report["runs"]
    for name in [*report["detectors"], "fused"]:
        row = [name]
        for key in ("frame_auc_roc", "frame_auc_pr"):
            values = {m: runs[m]["detectors"][name][key] for m in methods}
            row += [fmt(values[m]) for m in methods]
            row += [fmt(None if values[m] is None or values[base] is None else values[m] - values[base])
                    for m in others]
        for m in methods:
            d = runs[m]["detectors"][name]
            row.append("" if d["fit_s"] is None else fmt((d["fit_s"] or 0) + (d["calibrate_s"] or 0), 1))
        lines.append("| " + " | ".join(row) + " |")
    modes = sorted({mode for m in methods for d in runs[m]["detectors"].values()
                    for mode in d.get("per_failure_mode", {})})
    if modes:  # frame AUC-ROC of each failure mode against the nominal frames (when eval reports it)
        lines += ["", "| detector | flow | " + " | ".join(modes) + " |", "|" + "---|" * (len(modes) + 2)]
        for name in [*report["detectors"], "fused"]:
            per = {m: runs[m]["detectors"][name].get("per_failure_mode", {}) for m in methods}
            for m in methods:
                cells = " | ".join(fmt(per[m].get(mode)) for mode in modes)
                lines.append(f"| {name} | {m} | {cells} |")
            for m in others:
                diffs = [None if per[m].get(mode) is None or per[base].get(mode) is None
                         else per[m][mode] - per[base][mode] for mode in modes]
                lines.append(f"| {name} | {m} - {base} | " + " | ".join(fmt(d) for d in diffs) + " |")
    timing = report["timing"]
    lines += ["", "| flow method | working size | median ms/frame (wall) | median CPU ms | ratio to "
              f"{base} (wall) | taskmon fit wall s | taskmon eval wall s |", "|---|---|---|---|---|---|---|"]
    for m in methods:
        t, r = timing["methods"][m], runs[m]
        lines.append(f"| {m} | {t['working_size'][0]}x{t['working_size'][1]} | {t['median_ms']:.1f} | "
                     f"{t['median_cpu_ms']:.1f} | {t['ratio_to_' + base]:.1f} | {fmt(r['fit_wall_s'], 0)} | "
                     f"{fmt(r['eval_wall_s'], 0)} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", required=True, help="bundled task name or task YAML path")
    parser.add_argument("--trials", required=True, type=Path, help="simulated dataset folder with split.json")
    parser.add_argument("--detectors", default="motion_expectation,camera_residual")
    parser.add_argument("--methods", default="dis,tvl1", help="flow methods; the first is the baseline")
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--width", type=int, default=None,
                        help="working width of every motion feature, the same for all methods (default 320)")
    parser.add_argument("--subset", default=None,
                        help="e.g. train=8,val=4,test=16: the first N trials of each split")
    parser.add_argument("--eval-trials", type=Path, default=None,
                        help="evaluate on this dataset's test split instead (e.g. the full dataset after a "
                             "--subset fit); results go to OUT/<method>/eval_on_<folder name>")
    parser.add_argument("--timing-frames", type=int, default=20, help="frame pairs the speed is measured on")
    parser.add_argument("--timing-only", action="store_true", help="stop after the speed measurement")
    parser.add_argument("--reuse", action="store_true", help="keep fits / evals already under --out")
    args = parser.parse_args()

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    detectors = [d.strip() for d in args.detectors.split(",") if d.strip()]
    check_methods(methods)
    if not (args.trials / "split.json").exists():
        fail(f"--trials {args.trials}: no split.json (a dataset from `taskmon simulate` is needed)")
    args.out.mkdir(parents=True, exist_ok=True)
    data = args.trials if args.subset is None else subset_dataset(args.trials, args.subset, args.out / "data")

    eval_data = data if args.eval_trials is None else args.eval_trials
    eval_name = "eval" if args.eval_trials is None else f"eval_on_{args.eval_trials.resolve().name}"
    if not (eval_data / "split.json").exists():
        fail(f"--eval-trials {eval_data}: no split.json")
    print(f"flow speed on {args.timing_frames} frame pairs:", flush=True)
    timing = time_flow(data, methods, args.width, args.timing_frames)
    report: dict[str, Any] = {"task": args.task, "trials": str(args.trials), "data": str(data),
                              "subset": args.subset, "split": json.loads((data / "split.json").read_text()),
                              "eval_trials": str(eval_data), "width": args.width, "detectors": detectors,
                              "methods": methods,
                              "timing": timing, "runs": {}}
    stem = "flow_method_auc" if args.eval_trials is None else f"flow_method_auc_{eval_name}"
    json_path = args.out / f"{stem}.json"
    json_path.write_text(json.dumps(report, indent=1))
    if args.timing_only:
        return
    for method in methods:
        report["runs"][method] = run_method(args.task, data, eval_data, eval_name, detectors, method,
                                            args.width, args.out, args.reuse)
        json_path.write_text(json.dumps(report, indent=1))  # a cut-short run keeps its finished methods
    table = markdown(report)
    (args.out / f"{stem}.md").write_text(table)
    print(table)


if __name__ == "__main__":
    main()
