"""Thousands of trials (issue 17): workers, the disk feature cache, streaming eval and Ray, as ratios in one run.

    python benchmarks/batch_scale.py            # the issue's sizes (long: an hour or more on 2 cores)
    python benchmarks/batch_scale.py --quick    # small sizes, a few minutes: the same checks, smaller numbers

Every ratio compares runs made by this script in this run, on this machine:

1. **workers**: ``taskmon eval`` of ``--eval-trials`` simulated Bookshelf trials (320x240) with
   ``--workers 1`` and ``--workers 2`` (no feature cache, so both compute everything), ``--repeats``
   times alternating; the median wall seconds, their ratio (target >= 1.7x) and whether metrics.json is
   identical. A ratio needs two idle cores: on a loaded machine it says so much about the load.
2. **cache**: ``taskmon fit`` of ``camera_residual, body_residual, flow_prediction, motion_expectation``
   on ``--fit-trials`` trials into an empty cache, then again (same trials, the cache now filled);
   the ratio first / second (target >= 5x) and whether the thresholds are identical.
3. **memory**: ``taskmon eval`` of ``--memory-trials`` short trials (160x120 at 10 fps, about 50 frames)
   with ``--workers 2``,
   sampling the eval process tree's resident memory after each finished trial file; the peak growth
   between trial 10% and the last (target < 200 MB at 1,000 trials).
4. **ray**: the eval of (1) with ``--engine ray`` on a local instance with 2 CPUs; metrics.json identical
   to the local pool's (skipped without the ray package).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FIT_DETECTORS = "camera_residual,body_residual,flow_prediction,motion_expectation"
TASK = "bookshelf_place"


def taskmon(*args: str, env: dict[str, str] | None = None) -> float:
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "taskmon", *args], capture_output=True, text=True,
                          env={**os.environ, **(env or {})})
    if done.returncode != 0:
        sys.exit(f"failed: taskmon {' '.join(args)}\n{done.stderr[-3000:]}")
    return time.perf_counter() - started


def simulate(out: Path, trials: int, size: str, seed: int, fps: float | None = None) -> Path:
    if not (out / "trial_0000").exists():
        extra = ["--fps", str(fps)] if fps else []
        taskmon("simulate", "--task", TASK, "--trials", str(trials), "--seed", str(seed), "--size", size,
                "--out", str(out), *extra)
    return out


def thresholds(models: Path) -> dict:
    out = {}
    for entry in json.loads((models / "models.json").read_text())["detectors"]:
        meta = json.loads((models / entry["dir"] / "detector.json").read_text())
        out[entry["name"]] = meta["calibration"]
    return out


def metrics_of(folder: Path) -> dict:
    return json.loads((folder / "metrics.json").read_text())


def tree_rss_mb(pid: int) -> float:
    """Resident memory of a process and its children (Linux /proc), MB."""
    total = 0
    todo = [pid]
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/statm") as f:
                total += int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
            with open(f"/proc/{p}/task/{p}/children") as f:
                todo += [int(c) for c in f.read().split()]
        except (OSError, ValueError):
            continue
    return total / 1e6


def workers_ratio(root: Path, args: argparse.Namespace) -> tuple[float, bool, Path, dict]:
    data = simulate(root / "eval_data", args.eval_trials, args.eval_size, args.seed)
    models = root / "eval_models"
    if not (models / "models.json").exists():
        taskmon("fit", "--task", TASK, "--trials", str(data), "--out", str(models), "--detectors", args.eval_detectors,
                "--quiet", "--no-cache")
    seconds: dict[int, list[float]] = {1: [], 2: []}
    written: dict[int, dict] = {}
    for r in range(args.repeats):
        for workers in (1, 2):
            out = root / f"eval_w{workers}_{r}"
            seconds[workers].append(taskmon("eval", "--task", TASK, "--trials", str(data), "--models", str(models),
                                            "--out", str(out), "--workers", str(workers), "--no-cache", "--quiet"))
            written[workers] = metrics_of(out)
            print(f"  repeat {r}: eval --workers {workers}: {seconds[workers][-1]:7.1f} s", flush=True)
    ratio = statistics.median(seconds[1]) / statistics.median(seconds[2])
    return ratio, written[1] == written[2], data, written[2]


def cache_ratio(root: Path, args: argparse.Namespace) -> tuple[float, bool]:
    data = simulate(root / "fit_data", args.fit_trials, args.fit_size, args.seed + 1)
    cache = root / "fit_cache"
    shutil.rmtree(cache, ignore_errors=True)  # the first fit starts from an empty cache, also on a rerun
    first = taskmon("fit", "--task", TASK, "--trials", str(data), "--out", str(root / "fit_first"), "--detectors",
                    FIT_DETECTORS, "--quiet", "--cache-dir", str(cache), "--force")
    print(f"  fit, empty cache:  {first:7.1f} s", flush=True)
    second = taskmon("fit", "--task", TASK, "--trials", str(data), "--out", str(root / "fit_second"), "--detectors",
                     FIT_DETECTORS, "--quiet", "--cache-dir", str(cache), "--force")
    print(f"  fit, filled cache: {second:7.1f} s", flush=True)
    return first / second, thresholds(root / "fit_first") == thresholds(root / "fit_second")


def memory_growth(root: Path, args: argparse.Namespace) -> tuple[float, int]:
    data = simulate(root / "memory_data", args.memory_trials, "160x120", args.seed + 2, fps=10)
    models = root / "memory_models"
    if not (models / "models.json").exists():
        taskmon("fit", "--task", TASK, "--trials", str(data), "--out", str(models), "--detectors", "expectations",
                "--quiet", "--no-cache")
    (data / "split.json").unlink(missing_ok=True)  # evaluate every trial, not only the test split
    out = root / "memory_eval"
    n = args.memory_trials
    process = subprocess.Popen([sys.executable, "-m", "taskmon", "eval", "--task", TASK, "--trials", str(data),
                                "--models", str(models), "--out", str(out), "--workers", "2", "--no-cache",
                                "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    samples: list[tuple[int, float]] = []
    while process.poll() is None:
        done = len(list((out / "trials").glob("*.scores"))) if (out / "trials").is_dir() else 0
        samples.append((done, tree_rss_mb(process.pid)))
        time.sleep(0.5)
    if process.returncode != 0:
        sys.exit(f"memory eval failed: {process.stderr.read()[-3000:]}")  # type: ignore[union-attr]
    start = max(1, n // 10)
    at_start = [rss for done, rss in samples if done >= start]
    if not at_start:
        return float("nan"), n
    baseline = at_start[0]
    return max(at_start) - baseline, n


def ray_same(root: Path, data: Path, pooled: dict) -> bool | None:
    try:
        import ray  # noqa: F401
    except ModuleNotFoundError:
        return None
    out = root / "eval_ray"
    seconds = taskmon("eval", "--task", TASK, "--trials", str(data), "--models", str(root / "eval_models"),
                      "--out", str(out), "--engine", "ray", "--workers", "2", "--no-cache", "--quiet")
    print(f"  eval --engine ray (local, 2 CPUs): {seconds:7.1f} s", flush=True)
    return metrics_of(out) == pooled


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (minutes, not hours)")
    parser.add_argument("--out", type=Path, default=None, help="working folder (default: a new temporary one)")
    parser.add_argument("--seed", type=int, default=17)
    parser.add_argument("--only", nargs="*", choices=("workers", "cache", "memory", "ray"), default=None)
    args = parser.parse_args()
    quick = args.quick
    args.eval_trials, args.eval_size = (12, "160x120") if quick else (40, "320x240")
    args.eval_detectors = "expectations,camera_residual,body_residual" if quick else \
        "expectations,camera_residual,body_residual,motion_expectation"
    args.fit_trials, args.fit_size = (12, "160x120") if quick else (50, "320x240")
    args.memory_trials = 120 if quick else 1000
    args.repeats = 1 if quick else 2
    only = set(args.only or ("workers", "cache", "memory", "ray"))
    root = args.out or Path(tempfile.mkdtemp(prefix="batch_scale_"))
    print(f"working in {root} ({'quick' if quick else 'full'} sizes, {os.cpu_count()} cores)")
    ok = True
    pooled: dict = {}
    data = None
    if "workers" in only or "ray" in only:
        print(f"1. eval of {args.eval_trials} trials at {args.eval_size}, 1 vs 2 workers")
        ratio, same, data, pooled = workers_ratio(root, args)
        print(f"   eval 1 worker / 2 workers: {ratio:.2f}x (target >= 1.7x); metrics identical: "
              f"{'yes' if same else 'NO'}")
        ok &= same
    if "cache" in only:
        print(f"2. fit of {FIT_DETECTORS} on {args.fit_trials} trials at {args.fit_size}, twice")
        ratio, same = cache_ratio(root, args)
        print(f"   first fit / second fit (disk cache): {ratio:.2f}x (target >= 5x); thresholds identical: "
              f"{'yes' if same else 'NO'}")
        ok &= same
    if "memory" in only:
        print(f"3. eval of {args.memory_trials} short trials (160x120, 10 fps), resident memory")
        growth, n = memory_growth(root, args)
        print(f"   peak memory growth from trial {max(1, n // 10)} to trial {n}: "
              f"{growth:.0f} MB (target < 200 MB)")
    if "ray" in only and data is not None:
        print("4. eval with --engine ray on a local instance")
        same_ray = ray_same(root, data, pooled)
        print("   ray skipped: the ray package is not installed" if same_ray is None else
              f"   metrics.json identical to the local pool's: {'yes' if same_ray else 'NO'}")
        ok &= same_ray is not False
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
