"""A forked worker (the local process pool of --workers) must not hang on a video the parent had open."""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os

import cv2
import numpy as np
import pytest

from taskmon.trial.trial import FrameSource

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="fork only")


def _write_video(path, frames: int = 40) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (64, 48))
    rng = np.random.default_rng(0)
    for _ in range(frames):
        writer.write(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    writer.release()


def _child(source: FrameSource, queue) -> None:
    frame = source[7]  # reads, then drops the parent's reader as the worker's work ends
    queue.put(frame.shape)
    del source


def test_a_forked_worker_reads_and_drops_a_video_the_parent_had_open(tmp_path):
    path = tmp_path / "cam.mp4"
    _write_video(path)
    source = FrameSource.from_video(path)
    parent_frame = source[3]  # the parent's decoder is open (with its threads) when the worker forks
    ctx = mp.get_context("fork")
    queue = ctx.Queue()
    child = ctx.Process(target=_child, args=(source, queue))
    child.start()
    child.join(timeout=60)
    if child.is_alive():
        child.kill()
        pytest.fail("the forked worker hung freeing the video decoder it inherited")
    assert child.exitcode == 0
    assert queue.get(timeout=5) == parent_frame.shape
    assert source[4].shape == parent_frame.shape  # the parent's reader still works


SCRIPT = """
import os, signal, sys, time
from taskmon.atomic import output_lock
with output_lock(sys.argv[1], "taskmon test"):
    pid = os.fork()
    if pid == 0:  # a worker that outlives the run (its output closed, so the test does not wait on it)
        os.close(1)
        os.close(2)
        time.sleep(60)
        os._exit(0)
    print(pid, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)  # the run is killed while its worker goes on
"""


def test_a_worker_outliving_a_killed_run_does_not_keep_its_output_lock(tmp_path):
    import signal
    import subprocess
    import sys

    from taskmon.atomic import output_lock

    out = tmp_path / "reports"
    done = subprocess.run([sys.executable, "-c", SCRIPT, str(out)], capture_output=True, text=True, timeout=60)
    worker = int(done.stdout.split()[0])
    try:
        os.kill(worker, 0)  # the worker is still running
        with output_lock(out, "taskmon monitor"):  # and yet a new run takes the killed run's lock over
            pass
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(worker, signal.SIGKILL)
