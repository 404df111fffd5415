"""Replay bad inputs as a user would, through the command line, and print what taskmon did with each.

Every probe runs ``python -m taskmon ...`` in a temporary folder and is
judged from the outside: its exit code, its output and the files it left.

- **clear error**: non-zero exit, no traceback, a message naming the file (``taskmon <command>: error:``
  and the next line, or ``validate``'s problem lines);
- **unclear error**: non-zero exit without such a message;
- **traceback**: a Python traceback anywhere in the output (always a failure);
- **silent**: exit 0 on an input that should have been refused;
- **ok**: exit 0 where success is right (a stale lock taken over, ``--force``);
- **lost file**: the probe's own check of the files at final paths failed
  (a truncated file, a stale file left beside new ones, an old file lost).

    python benchmarks/bad_inputs.py             # the table; exit 1 when a probe fails
    python benchmarks/bad_inputs.py --json out.json --keep /tmp/probes

About 3 minutes on two cores: it simulates a small dataset and fits a
models folder first, then damages copies of them.
"""

from __future__ import annotations

import argparse
import json
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
TASK = "handover_r2h"
TRACEBACK = "Traceback (most recent call last)"


@dataclass
class Probe:
    family: str
    name: str
    argv: list[str]  # after ``python -m taskmon``
    expect: str = "error"  # "error": must be refused clearly; "ok": must succeed
    ulimit_f: int | None = None  # file-size limit in 1 KiB blocks, as ``ulimit -f``
    check: Callable[[], str | None] | None = None  # a problem with the files left, or None
    timeout: float = 300.0


@dataclass
class Outcome:
    probe: Probe
    behaviour: str
    exit_code: int | None
    seconds: float
    message: str
    passed: bool
    notes: list[str] = field(default_factory=list)


def taskmon_cmd(argv: list[str], ulimit_f: int | None = None) -> list[str]:
    cmd = [sys.executable, "-m", "taskmon", *argv]
    if ulimit_f is None:
        return cmd
    return ["bash", "-c", f'ulimit -f {ulimit_f} && exec "$@"', "bash", *cmd]


def first_message(stdout: str, stderr: str) -> str:
    """The line that explains a refusal: after ``taskmon <command>: error:``, else the last line naming a path."""
    lines = [line.strip() for line in stderr.splitlines() if line.strip()]
    for i, line in enumerate(lines):
        if line.startswith("taskmon ") and line.endswith("error:"):
            return lines[i + 1] if i + 1 < len(lines) else line
    named = [line.strip() for line in (stdout + "\n" + stderr).splitlines() if ": " in line and "/" in line]
    return named[-1] if named else ""


def run_probe(probe: Probe, cwd: Path) -> Outcome:
    start = time.perf_counter()
    try:
        done = subprocess.run(taskmon_cmd(probe.argv, probe.ulimit_f), cwd=cwd, capture_output=True, text=True,
                              timeout=probe.timeout, errors="replace")
    except subprocess.TimeoutExpired:
        return Outcome(probe, "hang", None, time.perf_counter() - start, f"no answer in {probe.timeout:.0f} s", False)
    seconds = time.perf_counter() - start
    output = done.stdout + done.stderr
    message = first_message(done.stdout, done.stderr)
    if TRACEBACK in output:
        tail = [line for line in output.splitlines() if line.strip()]
        return Outcome(probe, "traceback", done.returncode, seconds, tail[-1] if tail else "", False)
    if done.returncode == 0:
        behaviour = "ok" if probe.expect == "ok" else "silent"
        message = "exit 0" + (", files as expected" if probe.check else "")
    elif "/" in message:  # a message that names the file
        behaviour = "clear error" if probe.expect == "error" else "refused"
    else:
        behaviour = "unclear error"
    passed = behaviour in ("clear error", "ok")
    outcome = Outcome(probe, behaviour, done.returncode, seconds, message, passed)
    problem = probe.check() if probe.check else None
    if problem:
        outcome.behaviour, outcome.passed = "lost file", False
        outcome.notes.append(problem)
    return outcome


# -- inputs ---------------------------------------------------------------------------------------------------

def valid_task_text() -> str:
    return (REPO / "tasks" / f"{TASK}.yaml").read_text(encoding="utf-8")


def alias_bomb(levels: int = 9, width: int = 9) -> str:
    lines = ['a0: &a0 ["lol"]']
    for i in range(1, levels):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * width) + "]")
    return "\n".join(lines) + "\n"


def yaml_probes(root: Path) -> list[Probe]:
    folder = root / "yaml"
    folder.mkdir()
    text = valid_task_text()
    files: dict[str, str | bytes] = {
        "syntax": "task: [unclosed\nactions: {\n",
        "types": text.replace("schema_version: 1", 'schema_version: "one"', 1),
        "unknown key": text.replace("schema_version: 1", "schema_version: 1\ncolour: red", 1),
        "duplicate key": text.replace("schema_version: 1", "schema_version: 1\nschema_version: 1", 1),
        "alias bomb": alias_bomb(),
        "non-UTF-8": b"task: caf\xe9\nschema_version: 1\n",
        "empty": "",
    }
    probes = []
    for name, content in files.items():
        path = folder / (name.replace(" ", "_") + ".yaml")
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content, encoding="utf-8")
        probes.append(Probe("yaml", name, ["validate", str(path)]))
    big = folder / "fifty_mb.yaml"
    with open(big, "w", encoding="utf-8") as handle:
        handle.write(text)
        handle.write(("# " + "x" * 98 + "\n") * 500_000)
    probes.append(Probe("yaml", "50 MB file", ["validate", str(big)]))
    probes.append(Probe("yaml", "a directory", ["validate", str(folder)]))
    mapping = folder / "mapping_bomb.yaml"
    mapping.write_text(alias_bomb(), encoding="utf-8")
    probes.append(Probe("yaml", "alias bomb as bag mapping",
                        ["import-bag", str(folder / "no.bag"), "--mapping", str(mapping), "--out", str(root / "mb")]))
    return probes


def damaged_copy(source: Path, dest: Path) -> Path:
    shutil.copytree(source, dest)
    return dest


def trial_probes(root: Path, data: Path) -> list[Probe]:
    folder = root / "trials"
    folder.mkdir()
    trial = data / "trial_0000"
    video = (trial / "head_cam.mp4").read_bytes()
    probes = []

    t = damaged_copy(trial, folder / "truncated_mp4")
    (t / "head_cam.mp4").write_bytes(video[: len(video) // 2])
    probes.append(Probe("trial", "truncated mp4", ["info", str(t)]))

    t = damaged_copy(trial, folder / "zero_byte_mp4")
    (t / "head_cam.mp4").write_bytes(b"")
    probes.append(Probe("trial", "zero-byte mp4", ["info", str(t)]))

    t = damaged_copy(trial, folder / "corrupted_mp4")
    rng = np.random.default_rng(0)
    damaged = bytearray(video)
    damaged[64:len(video) - 64] = rng.integers(0, 256, size=len(video) - 128, dtype=np.uint8).tobytes()
    (t / "head_cam.mp4").write_bytes(bytes(damaged))
    probes.append(Probe("trial", "corrupted mp4", ["info", str(t)]))

    t = damaged_copy(trial, folder / "nan_timestamps")
    times = np.load(t / "head_cam_ts.npy")
    times[len(times) // 2] = np.nan
    np.save(t / "head_cam_ts.npy", times)
    probes.append(Probe("trial", "NaN timestamps", ["info", str(t)]))
    return probes


def model_probes(root: Path, data: Path, models: Path) -> list[Probe]:
    from safetensors.numpy import load_file, save_file

    folder = root / "models"
    folder.mkdir()
    detector = "expectations"
    tensors = Path("detectors") / detector / "tensors.safetensors"
    config = Path("detectors") / detector / "detector.json"
    original = (models / tensors).read_bytes()
    probes = []

    def monitor(models_dir: Path, name: str) -> list[str]:
        return ["monitor", "--task", TASK, "--trial", str(data / "trial_0000"), "--models", str(models_dir),
                "--out", str(root / "monitor_out" / name), "--no-html", "--no-video"]

    m = damaged_copy(models, folder / "corrupted")
    damaged = bytearray(original)
    for i in range(8, min(len(damaged), 40)):
        damaged[i] ^= 0x5A
    (m / tensors).write_bytes(bytes(damaged))
    probes.append(Probe("model", "corrupted safetensors", monitor(m, "corrupted")))

    m = damaged_copy(models, folder / "truncated")
    (m / tensors).write_bytes(original[: max(1, len(original) // 2)])
    probes.append(Probe("model", "truncated safetensors", monitor(m, "truncated")))

    m = damaged_copy(models, folder / "nan")
    arrays = load_file(str(m / tensors))
    arrays["nominal_mean"] = np.array([0.0, np.nan, 1.0])
    save_file(arrays, str(m / tensors), metadata={"format": "taskmon-detector", "type": detector})
    probes.append(Probe("model", "NaN tensors", monitor(m, "nan")))

    m = damaged_copy(models, folder / "other_task")
    meta = json.loads((m / config).read_text())
    meta["task"] = "bookshelf_place"
    (m / config).write_text(json.dumps(meta, indent=1))
    probes.append(Probe("model", "another task's detector", monitor(m, "other_task")))
    return probes


def bag_probes(root: Path) -> list[Probe]:
    try:
        sys.path.insert(0, str(REPO / "tests"))
        from test_bags import ROS1_MAPPING, write_ros1_bag
    except ImportError as exc:  # rosbags (the 'bags' extra) is not installed
        print(f"bag probes skipped: {exc}", file=sys.stderr)
        return []
    folder = root / "bags"
    folder.mkdir()
    bag = folder / "demo.bag"
    write_ros1_bag(bag)
    mapping = folder / "mapping.yaml"
    mapping.write_text(ROS1_MAPPING, encoding="utf-8")
    truncated = folder / "truncated.bag"
    data = bag.read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    out = root / "bag_trial"
    return [Probe("bag", "truncated bag", ["import-bag", str(truncated), "--mapping", str(mapping), "--out", str(out)],
                  check=lambda: f"{out} exists after a failed import" if out.exists() else None)]


def damaged_files(folder: Path) -> str | None:
    """The first file under ``folder`` that does not parse (or a temporary file left behind), or None."""
    from safetensors import safe_open

    if not folder.exists():
        return None
    for path in sorted(folder.rglob("*")):
        if not path.is_file():
            continue
        if path.name.startswith(".taskmon-tmp-"):
            return f"{path}: temporary file left behind"
        try:
            if path.suffix == ".json":
                json.loads(path.read_text(encoding="utf-8"))
            elif path.suffix == ".npy":
                np.load(path, allow_pickle=False)
            elif path.suffix == ".safetensors":
                with safe_open(str(path), framework="numpy") as f:
                    [f.get_tensor(k) for k in f.keys()]
            elif path.suffix == ".html" and not path.read_text(encoding="utf-8").rstrip().endswith("</html>"):
                raise ValueError("cut short")
        except Exception as exc:  # noqa: BLE001 - any failure to parse is the finding
            return f"{path}: truncated or unreadable at its final path ({type(exc).__name__})"
    return None


def pipeline_probes(root: Path, data: Path, models: Path) -> list[Probe]:
    """Disk full in fit and monitor: their writes belong to taskmon/pipeline (another branch); shown for the record."""
    fit_out, monitor_out = root / "fit_full", root / "monitor_full"
    return [
        Probe("pipeline", "disk full (ulimit -f 0) in fit",  # its files are small: no byte may be written
              ["fit", "--task", TASK, "--trials", str(data), "--out", str(fit_out), "--detectors", "expectations",
               "--quiet"], ulimit_f=0, check=lambda: damaged_files(fit_out)),
        Probe("pipeline", "disk full (ulimit -f 16) in monitor",
              ["monitor", "--task", TASK, "--trial", str(data / "trial_0000"), "--models", str(models),
               "--out", str(monitor_out)], ulimit_f=16, check=lambda: damaged_files(monitor_out)),
    ]


def folder_probes(root: Path) -> list[Probe]:
    """Non-empty --out, --force, disk full; the concurrent run is :func:`concurrent_probe`."""
    sim = ["simulate", "--task", TASK, "--trials", "1", "--size", "64x48", "--workers", "1", "--json"]
    full = root / "full_disk"
    kept = root / "kept"
    kept.mkdir()
    (kept / "trial_of_yesterday.txt").write_text("precious")
    forced = root / "forced"
    forced.mkdir()
    (forced / "stale_file.npy").write_text("old")

    def kept_intact() -> str | None:
        names = sorted(p.name for p in kept.iterdir())
        return None if names == ["trial_of_yesterday.txt"] else f"{kept} now holds {names}"

    def replaced_whole() -> str | None:
        if (forced / "stale_file.npy").exists():
            return f"{forced / 'stale_file.npy'}: stale file of the old content left beside the new one"
        return None if (forced / "split.json").exists() else f"{forced / 'split.json'} missing"

    def nothing_at_final_path() -> str | None:
        return f"{full} exists after the disk filled up" if full.exists() else None

    return [
        Probe("folders", "simulate into a non-empty folder", sim + ["--out", str(kept)], check=kept_intact),
        Probe("folders", "simulate --force replaces whole", sim + ["--out", str(forced), "--force"], expect="ok",
              check=replaced_whole),
        Probe("folders", "disk full (ulimit -f 16) in simulate", sim + ["--out", str(full)], ulimit_f=16,
              check=nothing_at_final_path),
    ]


def taken_over(out: Path) -> str | None:
    if not (out / "split.json").exists():
        return f"{out / 'split.json'} missing"
    left = sorted(p.name for p in out.parent.glob(".taskmon-tmp-*"))
    return f"the killed run's temporaries are left beside {out}: {left}" if left else None


def concurrent_probe(root: Path) -> list[Outcome]:
    """Two runs into one folder: the second is refused naming the first; a killed run's lock is taken over."""
    out = root / "shared_out"
    lock = out.parent / f".{out.name}.taskmon-lock"
    first = subprocess.Popen(taskmon_cmd(["simulate", "--task", TASK, "--trials", "40", "--size", "64x48",
                                          "--workers", "1", "--json", "--out", str(out)]),
                             cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    outcomes = []
    try:
        deadline = time.monotonic() + 120
        while not lock.exists() and first.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        second = Probe("folders", "two runs into one folder",
                       ["simulate", "--task", TASK, "--trials", "1", "--size", "64x48", "--workers", "1", "--json",
                        "--out", str(out)])
        outcome = run_probe(second, root)
        if outcome.behaviour == "clear error" and f"pid {first.pid}" not in outcome.message:
            outcome.behaviour, outcome.passed = "unclear error", False
            outcome.notes.append("the message does not name the running process")
        outcomes.append(outcome)
    finally:
        first.send_signal(signal.SIGKILL)
        first.wait()
    stale = Probe("folders", "lock of a killed run taken over",
                  ["simulate", "--task", TASK, "--trials", "1", "--size", "64x48", "--workers", "1", "--json",
                   "--out", str(out), "--force"], expect="ok",
                  check=lambda: taken_over(out))
    outcomes.append(run_probe(stale, root))
    return outcomes


# -- the run ----------------------------------------------------------------------------------------------------

def setup(root: Path) -> tuple[Path, Path]:
    data, models = root / "data", root / "models_ok"
    for argv in (["simulate", "--task", TASK, "--trials", "6", "--seed", "0", "--size", "64x48", "--workers", "2",
                  "--json", "--out", str(data)],
                 ["fit", "--task", TASK, "--trials", str(data), "--out", str(models), "--detectors", "expectations",
                  "--quiet"]):
        done = subprocess.run(taskmon_cmd(argv), cwd=root, capture_output=True, text=True)
        if done.returncode != 0:
            sys.exit(f"setup failed: taskmon {' '.join(argv)}\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
    return data, models


def print_table(outcomes: list[Outcome], root: Path) -> None:
    """One row per probe; paths are shown relative to the probes' folder."""
    print(f"probes ran in {root} (paths below are relative to it)\n")
    rows = [("family", "probe", "behaviour", "exit", "s", "message")]
    for o in outcomes:
        message = "; ".join(o.notes) if o.notes else o.message
        message = message.replace(f"{root}/", "")
        message = message if len(message) <= 120 else message[:117] + "..."
        rows.append((o.probe.family, o.probe.name, o.behaviour + ("" if o.passed else "  <-- FAIL"),
                     "-" if o.exit_code is None else str(o.exit_code), f"{o.seconds:.1f}", message))
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    for r in rows:
        print("  ".join(r[i].ljust(widths[i]) for i in range(5)) + "  " + r[5])
    failed = [o for o in outcomes if not o.passed]
    print(f"\n{len(outcomes)} probes, {len(outcomes) - len(failed)} passed, {len(failed)} failed"
          + (f": {', '.join(o.probe.name for o in failed)}" if failed else ""))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=Path, default=None, help="also write the outcomes as JSON here")
    parser.add_argument("--keep", type=Path, default=None, help="work in this folder and keep it")
    args = parser.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="taskmon_bad_inputs_"))
    root.mkdir(parents=True, exist_ok=True)
    try:
        data, models = setup(root)
        probes = (yaml_probes(root) + trial_probes(root, data) + model_probes(root, data, models)
                  + bag_probes(root) + folder_probes(root) + pipeline_probes(root, data, models))
        outcomes = [run_probe(p, root) for p in probes] + concurrent_probe(root)
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)
    print_table(outcomes, root)
    if args.json:
        args.json.write_text(json.dumps([{"family": o.probe.family, "probe": o.probe.name, "behaviour": o.behaviour,
                                          "exit_code": o.exit_code, "seconds": round(o.seconds, 2),
                                          "message": o.message, "passed": o.passed, "notes": o.notes}
                                         for o in outcomes], indent=1))
    return 0 if all(o.passed for o in outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())
