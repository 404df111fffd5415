"""Nothing lost on bad input: atomic writes, disk full, no silent overwrite, one run per output folder.

Disk full is produced two ways: a file-size limit (``RLIMIT_FSIZE``) in a
subprocess, as ``ulimit -f`` would, and ``os.replace`` / ``os.write``
raising ENOSPC in-process.
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from taskmon.atomic import atomic_folder, lock_path, output_lock, write_bytes, write_text
from taskmon.cli import main
from taskmon.errors import TaskmonError
from taskmon.trial.native import read_trial, write_trial
from taskmon.trial.trial import WRENCH, WRENCH_AXES, Labels, Stream, Trial

REPO = Path(__file__).resolve().parents[1]


def small_trial(name: str = "t", frames: int = 12, seed: int = 0) -> Trial:
    rng = np.random.default_rng(seed)
    times = np.arange(frames) / 10.0
    return Trial(name=name, frame_times=times, streams={WRENCH: Stream(times, rng.normal(size=(frames, 6)),
                                                                       WRENCH_AXES)},
                 actions=np.zeros(frames, dtype=int), labels=Labels(outcome=0), task="toy", robot="toy")


def video_frames(frames: int = 12, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 255, size=(frames, 48, 64, 3), dtype=np.uint8)


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.rglob("*") if p.name.startswith(".taskmon-tmp-"))


def run_python(code: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


# -- atomic files and folders ------------------------------------------------------------------------------

def test_write_text_keeps_the_old_file_when_the_rename_fails(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "report.html"
    write_text(path, "old")

    def full(*_: object) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "replace", full)
    with pytest.raises(TaskmonError) as err:
        write_text(path, "new" * 1000)
    assert str(err.value).startswith(f"{path}: cannot write, disk full")
    assert "\n" not in str(err.value)
    assert path.read_text() == "old" and leftovers(tmp_path) == []


def test_write_bytes_disk_full_when_syncing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A file system with delayed allocation reports a full disk when the data is synced."""
    path = tmp_path / "tensors.safetensors"

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(TaskmonError, match="disk full"):
        write_bytes(path, b"x" * 100_000)
    assert not path.exists() and leftovers(tmp_path) == []


def test_write_bytes_under_a_file_size_limit(tmp_path: Path) -> None:
    path = tmp_path / "tensors.safetensors"
    path.write_bytes(b"old model")
    done = run_python("""
        import resource, sys
        from taskmon.atomic import write_bytes
        from taskmon.errors import TaskmonError
        resource.setrlimit(resource.RLIMIT_FSIZE, (10_000, 10_000))
        try:
            write_bytes(sys.argv[1], b"x" * 100_000)
        except TaskmonError as exc:
            print(exc)
            sys.exit(1)
    """, str(path))
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    assert done.stdout.strip().startswith(f"{path}: cannot write, disk full or file too large")
    assert path.read_bytes() == b"old model" and leftovers(tmp_path) == []


def test_atomic_folder_replaces_whole_or_not_at_all(tmp_path: Path) -> None:
    out = tmp_path / "trial"
    out.mkdir()
    (out / "stale.npy").write_text("old")
    with pytest.raises(TaskmonError, match="not empty; pass --force"):
        with atomic_folder(out):
            pass
    with pytest.raises(RuntimeError):
        with atomic_folder(out, replace=True) as tmp:
            (tmp / "new.npy").write_text("half")
            raise RuntimeError("interrupted")
    assert sorted(p.name for p in out.iterdir()) == ["stale.npy"] and leftovers(tmp_path) == []
    with atomic_folder(out, replace=True) as tmp:
        (tmp / "new.npy").write_text("whole")
    assert sorted(p.name for p in out.iterdir()) == ["new.npy"] and leftovers(tmp_path) == []


def test_write_trial_refuses_a_non_empty_folder_and_replaces_it_whole(tmp_path: Path) -> None:
    out = write_trial(small_trial(frames=12), tmp_path / "t", frames=video_frames(12))
    (out / "notes.txt").write_text("a file of the old trial")
    with pytest.raises(TaskmonError, match="not empty"):
        write_trial(small_trial(frames=8), out)
    assert read_trial(out).n_frames == 12
    write_trial(small_trial(frames=8, seed=1), out, replace=True)
    back = read_trial(out)
    assert back.n_frames == 8 and not back.has_video  # the old video is gone with the old trial
    assert not (out / "notes.txt").exists() and not (out / "head_cam.mp4").exists()
    assert (out / "labels" / "t.json").exists() and leftovers(tmp_path) == []


def test_disk_full_while_writing_a_trial_is_one_line_and_leaves_nothing(tmp_path: Path) -> None:
    """A file-size limit (``ulimit -f``) makes the video or an array fail; no trial folder appears."""
    code = """
        import resource, sys
        import numpy as np
        sys.path.insert(0, "tests")
        from test_atomic import small_trial, video_frames
        from taskmon.errors import TaskmonError
        from taskmon.trial.native import write_trial
        resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))
        try:
            write_trial(small_trial(frames=40), sys.argv[1], frames=video_frames(40))
        except TaskmonError as exc:
            print(exc)
            sys.exit(1)
    """
    out = tmp_path / "trial"
    done = run_python(code, str(out))
    assert done.returncode == 1, done.stdout + done.stderr
    message = done.stdout.strip()
    assert "\n" not in message and "Traceback" not in done.stderr
    assert str(out) in message and ("disk full" in message or "file size limit" in message)
    assert not out.exists() and leftovers(tmp_path) == []


def test_disk_full_in_simulate_cli(tmp_path: Path) -> None:
    """``taskmon simulate`` under ``ulimit -f``: exit 1, one line naming the path, no dataset at --out."""
    code = """
        import resource, sys
        from taskmon.cli import main
        resource.setrlimit(resource.RLIMIT_FSIZE, (30_000, 30_000))
        sys.exit(main(["simulate", "--task", "handover_r2h", "--trials", "1", "--out", sys.argv[1],
                       "--size", "64x48", "--workers", "1", "--json"]))
    """
    out = tmp_path / "data"
    done = run_python(code, str(out))
    assert done.returncode == 1, done.stdout + done.stderr
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert lines[0] == "taskmon simulate: error:" and "Traceback" not in done.stderr, done.stderr
    lines = lines[1:]
    assert len(lines) == 1, done.stderr
    assert str(out) in lines[0] and ("disk full" in lines[0] or "file size limit" in lines[0])
    assert not out.exists() and leftovers(tmp_path) == []
    assert not lock_path(out).exists()


# -- no silent overwrite -------------------------------------------------------------------------------------

def test_simulate_refuses_a_non_empty_folder_unless_force(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "data"
    out.mkdir()
    (out / "stale_trial").mkdir()
    (out / "stale_trial" / "head_cam_ts.npy").write_text("old")
    args = ["simulate", "--task", "handover_r2h", "--trials", "2", "--out", str(out), "--size", "64x48",
            "--workers", "1", "--json"]
    assert main(args) == 1
    assert "not empty; pass --force" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["stale_trial"]
    assert main(args + ["--force"]) == 0
    capsys.readouterr()
    assert sorted(p.name for p in out.iterdir()) == ["split.json", "trial_0000", "trial_0001"]
    assert read_trial(out / "trial_0001").n_frames > 0 and leftovers(tmp_path) == []


def test_import_bag_refuses_a_non_empty_folder_unless_force(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    pytest.importorskip("rosbags")
    sys.path.insert(0, str(REPO / "tests"))
    from test_bags import ROS1_MAPPING, write_ros1_bag

    bag = tmp_path / "demo.bag"
    write_ros1_bag(bag)
    mapping = tmp_path / "mapping.yaml"
    mapping.write_text(ROS1_MAPPING)
    out = tmp_path / "trial"
    out.mkdir()
    (out / "old_trial_notes.txt").write_text("a file of another trial")
    args = ["import-bag", str(bag), "--mapping", str(mapping), "--out", str(out)]
    assert main(args) == 1
    assert "not empty; pass --force" in capsys.readouterr().err
    assert (out / "old_trial_notes.txt").read_text() == "a file of another trial"
    assert main(args + ["--force"]) == 0
    capsys.readouterr()
    assert (out / "source.json").exists() and json.loads((out / "source.json").read_text())["bag"] == str(bag)
    assert read_trial(out).n_frames > 0
    assert not (out / "old_trial_notes.txt").exists()  # the stale file went with the old folder
    assert leftovers(tmp_path) == []


# -- one run at a time ------------------------------------------------------------------------------------

HOLDER = """
    import sys, time
    from taskmon.atomic import output_lock
    with output_lock(sys.argv[1], "taskmon simulate --holder"):
        print("locked", flush=True)
        sys.stdin.readline()
"""


def test_a_second_run_into_the_same_folder_is_refused_naming_the_holder(tmp_path: Path,
                                                                        capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "data"
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(HOLDER), str(out)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        with pytest.raises(TaskmonError) as err:
            with output_lock(out, "taskmon simulate"):
                pass
        message = str(err.value)
        assert message.startswith(f"{out}: another taskmon run writes here (pid {holder.pid} on ")
        assert "taskmon simulate --holder" in message
        assert os.uname().nodename in message
        args = ["simulate", "--task", "handover_r2h", "--trials", "1", "--out", str(out), "--size", "64x48",
                "--workers", "1", "--json"]
        assert main(args) == 1  # the command line is refused the same way, and writes nothing
        assert f"pid {holder.pid}" in capsys.readouterr().err
        assert not out.exists()
    finally:
        assert holder.stdin is not None
        holder.stdin.write("\n")
        holder.stdin.close()
        holder.wait(timeout=30)
    assert holder.returncode == 0 and not lock_path(out).exists()
    with output_lock(out, "taskmon simulate"):  # free again once the holder ended
        pass


def test_the_lock_of_a_dead_process_is_taken_over(tmp_path: Path) -> None:
    out = tmp_path / "data"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)
    lock = lock_path(out)
    lock.write_text(json.dumps({"pid": pid, "host": os.uname().nodename, "command": "taskmon simulate",
                                "started": "2026-01-01T00:00:00"}))
    with output_lock(out, "taskmon simulate --again") as held:
        assert held == lock
        info = json.loads(lock.read_text())
        assert info["pid"] == os.getpid() and info["command"] == "taskmon simulate --again"
    assert not lock.exists()


def test_a_killed_holder_leaves_a_lock_that_is_taken_over(tmp_path: Path) -> None:
    out = tmp_path / "data"
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(HOLDER), str(out)], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True, cwd=REPO)
    assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
    holder.kill()
    holder.wait(timeout=30)
    assert lock_path(out).exists()  # SIGKILL: nobody removed it
    half = tmp_path / ".taskmon-tmp-data-x1y2"  # what a run killed while building data/ leaves
    (half / "trial_0000").mkdir(parents=True)
    other = tmp_path / ".taskmon-tmp-database-x1y2"  # another folder's: not ours to remove
    other.mkdir()
    deadline = time.monotonic() + 5
    with output_lock(out, "taskmon simulate") as held:
        assert json.loads(held.read_text())["pid"] == os.getpid()
        assert not half.exists() and other.exists()
    assert time.monotonic() < deadline


def test_a_video_cut_short_is_never_taken_for_whole(tmp_path: Path) -> None:
    """The check behind every mp4 taskmon writes: the whole file passes, every cut of it fails."""
    from taskmon.trial.native import check_video_written

    out = write_trial(small_trial(frames=20), tmp_path / "t", frames=video_frames(20))
    video = (out / "head_cam.mp4").read_bytes()
    check_video_written(out / "head_cam.mp4", 20)
    cut = tmp_path / "cut.mp4"
    for keep in sorted({0, 7, 8, 40, len(video) // 3, len(video) // 2, len(video) - 9, len(video) - 1}):
        cut.write_bytes(video[:keep])
        with pytest.raises(TaskmonError, match="could not write all 20 frames"):
            check_video_written(cut, 20, shown_as=out / "final.mp4")


def test_the_current_folder_is_never_replaced(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    data = tmp_path / "data"
    (data / "trial_0000").mkdir(parents=True)
    monkeypatch.chdir(data / "trial_0000")
    for target in (Path("."), data):
        with pytest.raises(TaskmonError, match="is the current folder"):
            with atomic_folder(target, replace=True):
                pass
    assert (data / "trial_0000").is_dir() and leftovers(tmp_path) == []


def test_written_files_and_folders_get_the_usual_mode(tmp_path: Path) -> None:
    """Temporary names are created private (0600 / 0700); what lands at a final path follows the umask."""
    old = os.umask(0o022)
    try:
        text = write_text(tmp_path / "split.json", "{}")
        blob = write_bytes(tmp_path / "tensors.safetensors", b"x")
        trial = write_trial(small_trial(), tmp_path / "t")
    finally:
        os.umask(old)
    assert (text.stat().st_mode & 0o777, blob.stat().st_mode & 0o777) == (0o644, 0o644)
    assert trial.stat().st_mode & 0o777 == 0o755
