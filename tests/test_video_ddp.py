"""The video trainer under torchrun: two CPU processes on gloo train one epoch and agree."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest
from taskmon_plugins.video.detector import VideoClassifierDetector
from taskmon_plugins.video.toy import toy_task


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.slow
def test_two_process_gloo_run_trains_one_epoch(tmp_path):
    out = tmp_path / "video"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "TASKMON_DDP_BACKEND": "gloo"}
    command = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
               "--master_port", str(_free_port()), "-m", "taskmon_plugins.video.train", "--toy", "8",
               "--set", "epochs=1", "--set", "size=24", "--set", "n_frames=8", "--set", "width=4",
               "--set", "batch_size=2", "--set", "progress=false", "--set", "threads=1", "--out", str(out)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads([line for line in done.stdout.splitlines() if line.startswith("{")][-1])
    assert summary["world_size"] == 2 and summary["epochs"] == 1 and np.isfinite(summary["train_loss"][0])
    meta = json.loads((out / "detector.json").read_text())
    assert meta["state"]["training"]["world_size"] == 2
    loaded = VideoClassifierDetector.load(out, toy_task())
    assert loaded.model is not None
