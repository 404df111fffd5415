"""SIGKILL at random points of fit and monitor: every file at a final path parses (issue 13, item 2)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from toy_monitoring import toy_task, toy_trial

from taskmon.pipeline.models import load_models
from taskmon.task import load_task
from taskmon.trial.native import write_trial

TMP_MARK = ".taskmon-tmp-"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("kill")
    task = toy_task(detectors=[{"type": "expectations"}], actions=[
        {"id": 0, "name": "reach", "duration": {"max": 4.0}},
        {"id": 1, "name": "grasp", "duration": {"max": 2.0}},
        {"id": 2, "name": "carry", "duration": {"max": 6.0},
         "expectations": [{"name": "weight", "signal": "wrench.fz", "below": -5.0}]},
        {"id": 3, "name": "place", "duration": {"max": 4.0}},
    ])
    task_file = root / "task.yaml"
    task_file.write_text(yaml.safe_dump(task.model_dump(mode="json", exclude_none=True), sort_keys=False))
    trials = root / "trials"
    names = []
    for i in range(24):
        name = f"trial_{i:02d}"
        write_trial(toy_trial(name, seed=i, drop_at=45 if i % 3 == 0 else None, repeat=3), trials / name)
        names.append(name)
    (trials / "split.json").write_text(json.dumps({"train": names[1:6], "val": [], "test": names}))
    return task_file, trials, root


def _run_and_kill(args: list[str], after_s: float) -> int | None:
    proc = subprocess.Popen([sys.executable, "-m", "taskmon", *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    time.sleep(after_s)
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGKILL)
    return proc.wait()


def _final_files(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if p.is_file() and TMP_MARK not in str(p.relative_to(folder.parent))]


def test_killed_monitor_leaves_only_whole_reports(dataset) -> None:
    task_file, trials, root = dataset
    models = root / "models"
    assert subprocess.run([sys.executable, "-m", "taskmon", "fit", "--task", str(task_file), "--trials",
                           str(trials), "--out", str(models), "--quiet"], capture_output=True).returncode == 0
    rng = np.random.default_rng(5)
    for k, after in enumerate(sorted(rng.uniform(1.5, 6.0, size=3))):
        out = root / f"reports_{k}"
        _run_and_kill(["monitor", "--task", str(task_file), "--trial", str(trials), "--split", "test",
                       "--models", str(models), "--out", str(out), "--no-video"], float(after))
        for path in _final_files(out) if out.exists() else []:
            if path.suffix == ".json":
                json.loads(path.read_text())  # a truncated report would not parse
            elif path.suffix == ".html":
                assert path.read_text().rstrip().endswith("</html>"), path
        # a new run into the same folder takes the dead run's lock over and completes
    code = subprocess.run([sys.executable, "-m", "taskmon", "monitor", "--task", str(task_file), "--trial",
                           str(trials), "--split", "test", "--models", str(models), "--out", str(root / "reports_0"),
                           "--no-video"], capture_output=True, text=True)
    assert code.returncode == 0, code.stderr[-2000:]
    assert len(list((root / "reports_0").glob("*/report.json"))) == 24


def test_killed_fit_leaves_the_old_models_or_none(dataset) -> None:
    task_file, trials, root = dataset
    task = load_task(task_file)
    for k, after in enumerate((0.3, 1.0, 2.0)):
        out = root / f"models_{k}"
        code = _run_and_kill(["fit", "--task", str(task_file), "--trials", str(trials), "--out", str(out)], after)
        if out.exists():
            assert code == 0 or (out / "models.json").exists()
            load_models(out, task)  # whole, or not there at all: never half a models folder
        assert not any(p.name.startswith(TMP_MARK) and p.is_file() for p in (out.parent).iterdir())
