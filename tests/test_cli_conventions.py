"""Command-line conventions: -q / -v set the logging level, output into a closed pipe ends quietly."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys

import pytest
import yaml
from toy_monitoring import WeightDetector, installed, toy_task, toy_trial

from taskmon.cli import main
from taskmon.detectors import discovery
from taskmon.trial.native import write_trial


@pytest.fixture
def bare_task(tmp_path, monkeypatch):
    """A task that configures no detector (fit notes that it adds one) and a small dataset."""
    monkeypatch.setattr(discovery, "installed_detectors", lambda: installed(WeightDetector))
    spec = toy_task().model_dump(mode="json", exclude_none=True)
    spec.pop("detectors")
    task_file = tmp_path / "bare.yaml"
    task_file.write_text(yaml.safe_dump(spec))
    data = tmp_path / "data"
    for i in range(3):
        write_trial(toy_trial(f"train_{i}", seed=i), data / f"train_{i}")
    (data / "split.json").write_text(json.dumps({"train": ["train_0", "train_1", "train_2"], "val": [], "test": []}))
    return task_file, data


def fit(flags, task_file, data, out):
    return main([*flags, "fit", "--task", str(task_file), "--trials", str(data), "--out", str(out),
                 "--detectors", "toy_weight", "--target-fpr", "0", "--quiet"])


def test_notes_show_by_default_and_quiet_silences_them(bare_task, tmp_path, capsys):
    task_file, data = bare_task
    assert fit([], task_file, data, tmp_path / "m1") == 0
    captured = capsys.readouterr()
    assert "note: task 'toy_carry' does not configure 'toy_weight'" in captured.err
    assert "note: thresholds calibrated on the nominal training trials" in captured.err
    assert "debug:" not in captured.err
    assert fit(["-q"], task_file, data, tmp_path / "m2") == 0
    captured = capsys.readouterr()
    assert "note:" not in captured.err and captured.err == ""
    assert "fitted 1 detector for task toy_carry" in captured.out  # results stay on stdout
    assert (tmp_path / "m2" / "models.json").exists()


def test_verbose_shows_debug_messages(bare_task, tmp_path, capsys):
    task_file, data = bare_task
    assert fit(["--verbose"], task_file, data, tmp_path / "m") == 0
    err = capsys.readouterr().err
    assert "debug: taskmon.pipeline.fit: fitting toy_weight (toy_weight) on 3 trials" in err
    assert "debug: taskmon.pipeline.models: wrote" in err
    assert "note: task 'toy_carry' does not configure 'toy_weight'" in err  # notes too
    assert fit([], task_file, data, tmp_path / "m2") == 0  # the next command is back to the default level
    assert "debug:" not in capsys.readouterr().err
    logger = logging.getLogger("taskmon")
    assert logger.handlers == [] and logger.propagate  # a command leaves the logging set-up as it found it


def test_quiet_and_verbose_together_are_refused(capsys):
    with pytest.raises(SystemExit):
        main(["-q", "-v", "schema"])
    assert "not allowed with argument" in capsys.readouterr().err


def test_output_into_a_closed_pipe_ends_without_a_traceback():
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader is gone before anything is written, as after `| head -1`
    try:
        done = subprocess.run([sys.executable, "-m", "taskmon", "schema"], stdout=write_end,
                              stderr=subprocess.PIPE, timeout=120)
    finally:
        os.close(write_end)
    assert done.stderr.decode() == ""
    assert done.returncode == 141


def test_schema_through_head_prints_its_first_line():
    done = subprocess.run(f'"{sys.executable}" -m taskmon schema | head -1', shell=True, capture_output=True,
                          text=True, timeout=120)
    assert done.stdout == "{\n" and done.stderr == ""
