"""One fit run computes shared features once: ``taskmon fit`` of several motion detectors with and without
the feature store, timed in the same run (issue 12: "one fit pass computes shared features once").

    python benchmarks/fit_shared_features.py --trials 24 --size 160x120 --repeats 2

For each repeat it fits ``camera_residual, body_residual, motion_expectation`` on the same simulated
Bookshelf trials twice, alternating: with the store (the default) and without it
(``TASKMON_FEATURE_STORE_MB=0``); the plugin's own in-RAM flow memo is switched off in both
(``TASKMON_MOTION_MEMO_MB=0``) so the comparison is the store alone, and once more with both on (what a
user gets). Prints the median wall seconds per setting and the ratio, and checks that the thresholds
written to the models folders are identical (the store serves the values a computation gives).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DETECTORS = "camera_residual,body_residual,motion_expectation"


def taskmon(*args: str, env: dict[str, str] | None = None) -> float:
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "taskmon", *args], capture_output=True, text=True,
                          env={**os.environ, **(env or {})})
    if done.returncode != 0:
        sys.exit(f"failed: taskmon {' '.join(args)}\n{done.stderr[-3000:]}")
    return time.perf_counter() - started


def thresholds(models: Path) -> dict:
    out = {}
    for entry in json.loads((models / "models.json").read_text())["detectors"]:
        meta = json.loads((models / entry["dir"] / "detector.json").read_text())
        out[entry["name"]] = meta["calibration"]
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--trials", type=int, default=24)
    parser.add_argument("--size", default="160x120")
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    root = args.out or Path(tempfile.mkdtemp(prefix="fit_shared_"))
    data = root / "data"
    if not (data / "split.json").exists():
        taskmon("simulate", "--task", "bookshelf_place", "--trials", str(args.trials), "--seed", str(args.seed),
                "--size", args.size, "--out", str(data))
    settings = {
        "store": {"TASKMON_MOTION_MEMO_MB": "0"},
        "no store": {"TASKMON_MOTION_MEMO_MB": "0", "TASKMON_FEATURE_STORE_MB": "0"},
        "store + memo": {},
    }
    seconds: dict[str, list[float]] = {k: [] for k in settings}
    written: dict[str, dict] = {}
    for r in range(args.repeats):
        for name, env in settings.items():
            models = root / f"models_{name.replace(' ', '_').replace('+', 'and')}_{r}"
            seconds[name].append(taskmon("fit", "--task", "bookshelf_place", "--trials", str(data), "--out",
                                         str(models), "--detectors", DETECTORS, "--quiet", env=env))
            written[name] = thresholds(models)
            print(f"repeat {r}: {name:13s} {seconds[name][-1]:7.1f} s", flush=True)
    median = {k: statistics.median(v) for k, v in seconds.items()}
    same = written["store"] == written["no store"] == written["store + memo"]
    for name, value in median.items():
        print(f"{name:13s} median {value:7.1f} s")
    print(f"fit without the store / with it: {median['no store'] / median['store']:.2f}x "
          f"({args.trials} trials at {args.size}, detectors {DETECTORS})")
    print(f"thresholds identical across settings: {'yes' if same else 'no'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
