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
  (a truncated file, a stale file left beside new ones, an old file lost);
- **expected exit** / **wrong exit**: a probe that expects a documented exit code (3: a batch with a bad
  trial went on with the others) got it or not;
- **silent wrong result**: exit 0, but the probe's check of the result failed (NaN readings not counted,
  a stall not in ``health.stalls``); **pickle executed**: a pickle's payload ran;
- **killed, files whole**: a run killed with SIGKILL left only files that parse at final paths.

The families (docs/reliability.md has the list): yaml, trial, model, bag,
batch, folders, pipeline (disk full), kill (SIGKILL at seeded random points
of monitor and fit), monitor (a stalling detector, through the Python API).

    python benchmarks/bad_inputs.py             # the table; exit 1 when a probe fails
    python benchmarks/bad_inputs.py --json out.json --keep /tmp/probes

About 5 minutes on two cores: it simulates a small dataset and fits a
models folder (expectations and hmm) first, then damages copies of them.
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
    expect: str = "error"  # "error": refused clearly; "ok": must succeed; "either": a clear error or an
    # exit 0 whose ``check`` finds the right result; a number: that exit code, with ``check`` on the result
    ulimit_f: int | None = None  # file-size limit in 1 KiB blocks, as ``ulimit -f``
    check: Callable[[], str | None] | None = None  # a problem with the files left, or None
    timeout: float = 300.0
    failure: str = "lost file"  # the behaviour shown when ``check`` finds a problem ("silent wrong result")
    must_name: str | None = None  # text the output must contain (the bad trial's name, the tensor's key)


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
    if probe.expect.isdigit():  # an expected exit code (3: some trials failed, the others were processed)
        behaviour = "expected exit" if done.returncode == int(probe.expect) else "wrong exit"
        message = message or f"exit {done.returncode}"
    elif done.returncode == 0:
        behaviour = "ok" if probe.expect in ("ok", "either") else "silent"
        message = "exit 0" + (", result as expected" if probe.check else "")
    elif "/" in message:  # a message that names the file
        behaviour = "clear error" if probe.expect in ("error", "either") else "refused"
    else:
        behaviour = "unclear error"
    passed = behaviour in ("clear error", "ok", "expected exit")
    outcome = Outcome(probe, behaviour, done.returncode, seconds, message, passed)
    problem = probe.check() if probe.check else None
    if problem:
        outcome.behaviour, outcome.passed = probe.failure, False
        outcome.notes.append(problem)
    if outcome.passed and probe.must_name and probe.must_name not in output:
        outcome.behaviour, outcome.passed = "unclear error", False
        outcome.notes.append(f"the output does not name {probe.must_name!r}")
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


# -- the probe families added for the "Done when" --------------------------------------------------------

class PickleBomb:
    """Unpickling it creates ``path``: a refused pickle leaves no such file."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self) -> tuple[object, tuple[str, str]]:
        return (open, (self.path, "w"))


def not_created(marker: Path) -> Callable[[], str | None]:
    return lambda: f"{marker} was created: the pickle was executed" if marker.exists() else None


def report_counts_nan(out: Path, stream: str) -> Callable[[], str | None]:
    """On success the report must count the non-finite readings of ``stream`` (else the result is silently wrong)."""
    def check() -> str | None:
        report = out / "trial_0000" / "report.json"
        if not report.exists():
            report = out / "report.json"
        if not report.exists():
            return None  # refused: judged by its message
        nan = json.loads(report.read_text(encoding="utf-8"))["health"].get("nan_readings") or {}
        return None if any(stream in k for k in nan) else f"{report}: health.nan_readings is {nan}, {stream} not counted"
    return check


def more_trial_probes(root: Path, data: Path) -> list[Probe]:
    folder = root / "trials"
    trial = data / "trial_0000"
    probes = []

    def edited(name: str, file: str, edit: Callable[[np.ndarray], np.ndarray]) -> Path:
        t = damaged_copy(trial, folder / name)
        np.save(t / file, edit(np.load(t / file)))
        return t

    t = edited("frame_count_mismatch", "head_cam_ts.npy", lambda ts: ts[:-10])
    probes.append(Probe("trial", "frame-count mismatch (timestamps vs video)", ["info", str(t)]))
    t = edited("shuffled_timestamps", "head_cam_ts.npy", lambda ts: np.random.default_rng(1).permutation(ts))
    probes.append(Probe("trial", "shuffled timestamps", ["info", str(t)]))

    def duplicate(ts: np.ndarray) -> np.ndarray:
        ts = ts.copy()
        ts[6] = ts[5]
        return ts
    t = edited("duplicated_timestamps", "head_cam_ts.npy", duplicate)
    probes.append(Probe("trial", "duplicated timestamps", ["info", str(t)]))

    for name, file, value in (("NaN sensor values", "wrench.npy", np.nan), ("Inf sensor values", "joint_positions.npy",
                                                                         np.inf)):
        def poison(a: np.ndarray, value: float = value) -> np.ndarray:
            a = a.astype(np.float64)
            a[len(a) // 2, 1] = value
            return a
        t = edited(name.split()[0].lower() + "_sensors", file, poison)
        out = root / "monitor_out" / t.name
        stream = file.removesuffix(".npy")
        probes.append(Probe("trial", name, ["monitor", "--task", TASK, "--trial", str(t), "--models",
                                            str(root / "models_ok"), "--out", str(out), "--no-html", "--no-video"],
                            expect="either", check=report_counts_nan(out, stream), failure="silent wrong result"))

    t = edited("wrong_shape_wrench", "wrench.npy", lambda a: a[:, :4])
    probes.append(Probe("trial", "wrong array shape (wrench 4 columns)", ["info", str(t)]))
    t = edited("wrong_shape_joints", "joint_positions.npy", lambda a: a.ravel())
    probes.append(Probe("trial", "wrong array shape (joints 1-D)", ["info", str(t)]))

    def out_of_range(a: np.ndarray) -> np.ndarray:
        a = a.copy()
        a[len(a) // 2] = 99
        return a
    t = edited("out_of_range_labels", "robot_actions.npy", out_of_range)
    probes.append(Probe("trial", "out-of-range action labels", ["info", str(t)]))

    t = damaged_copy(trial, folder / "pickled_npy")
    marker = root / "PWNED_by_npy"
    np.save(t / "gripper.npy", np.array([PickleBomb(marker)], dtype=object), allow_pickle=True)
    probes.append(Probe("trial", "pickled .npy (nothing executed)", ["info", str(t)], check=not_created(marker),
                        failure="pickle executed"))
    return probes


def more_model_probes(root: Path, data: Path, models: Path) -> list[Probe]:
    from safetensors.numpy import load_file, save_file

    folder = root / "models"
    probes = []

    def monitor(models_dir: Path, name: str) -> list[str]:
        return ["monitor", "--task", TASK, "--trial", str(data / "trial_0000"), "--models", str(models_dir),
                "--out", str(root / "monitor_out" / name), "--no-html", "--no-video"]

    m = damaged_copy(models, folder / "path_escape")
    index = json.loads((m / "models.json").read_text())
    index["detectors"][0]["dir"] = "../../x"
    (m / "models.json").write_text(json.dumps(index, indent=1))
    probes.append(Probe("model", "path escape in models.json", monitor(m, "path_escape")))

    m = damaged_copy(models, folder / "renamed_pickle")
    marker = root / "PWNED_by_model"
    import pickle
    (m / "detectors" / "hmm" / "tensors.safetensors").write_bytes(pickle.dumps(PickleBomb(marker)))
    probes.append(Probe("model", "renamed pickle as safetensors", monitor(m, "renamed_pickle"),
                        check=not_created(marker), failure="pickle executed"))

    tensors = Path("detectors") / "hmm" / "tensors.safetensors"
    for name, key, edit in (("transmat", "model0.transmat", lambda a: a[:-1, :-1]),
                            ("means", "model2.means", lambda a: a[:, :-3]),
                            ("norm", "norm.center", lambda a: a[:-1])):
        m = damaged_copy(models, folder / f"wrong_shape_{name}")
        arrays = load_file(str(m / tensors))
        arrays[key] = np.ascontiguousarray(edit(arrays[key]))
        save_file(arrays, str(m / tensors), metadata={"format": "taskmon-detector", "type": "hmm"})
        probes.append(Probe("model", f"wrong tensor shape ({key})", monitor(m, f"wrong_shape_{name}"),
                            must_name=key))

    for name, detector, key, value in (("expectations", "expectations", "joint_names", 5),
                                       ("hmm", "hmm", "window_s", "long")):
        m = damaged_copy(models, folder / f"config_type_{name}")
        config = m / "detectors" / detector / "detector.json"
        meta = json.loads(config.read_text())
        meta["config"][key] = value
        config.write_text(json.dumps(meta, indent=1))
        probes.append(Probe("model", f"wrong config type ({detector}: {key})", monitor(m, f"config_type_{name}"),
                            must_name=key))
    return probes


def more_bag_probes(root: Path) -> list[Probe]:
    try:
        sys.path.insert(0, str(REPO / "tests"))
        from test_bags import ROS1_MAPPING
    except ImportError:
        return []
    folder = root / "bags"
    bag = folder / "demo.bag"
    probes = []
    for name, text in (("missing topic", ROS1_MAPPING.replace("topic: /joint_states, joints", "topic: /no_such_topic, "
                                                                                                "joints")),
                       ("wrong mapping (no such field)", ROS1_MAPPING.replace("field: wrench", "field: no.such.field"))):
        mapping = folder / (name.split()[0] + "_" + name.split()[1] + ".yaml")
        mapping.write_text(text, encoding="utf-8")
        out = root / f"bag_{mapping.stem}"
        probes.append(Probe("bag", name, ["import-bag", str(bag), "--mapping", str(mapping), "--out", str(out)],
                            check=lambda out=out: f"{out} exists after a failed import" if out.exists() else None))
    return probes


def batch_probes(root: Path, data: Path, models: Path) -> list[Probe]:
    """A dataset with one damaged trial: exit 3, the others processed, the bad one named (docs/pipeline.md)."""
    batch = damaged_copy(data, root / "batch_one_bad")
    video = batch / "trial_0002" / "head_cam.mp4"
    video.write_bytes(video.read_bytes()[:300])
    monitor_out, eval_out = root / "batch_reports", root / "batch_eval"
    others = [p.name for p in sorted(batch.glob("trial_*")) if p.name != "trial_0002"]

    def others_monitored() -> str | None:
        missing = [t for t in others if not (monitor_out / t / "report.json").exists()]
        return f"no report for {missing}" if missing else damaged_files(monitor_out)

    def eval_written() -> str | None:
        metrics = eval_out / "metrics.json"
        if not metrics.exists():
            return f"{metrics} missing"
        failed = json.loads(metrics.read_text(encoding="utf-8")).get("failed_trials")
        return None if "trial_0002" in json.dumps(failed) else f"{metrics}: failed_trials is {failed!r}"

    return [
        Probe("batch", "monitor over a dataset with one bad trial",
              ["monitor", "--task", TASK, "--trial", str(batch), "--models", str(models),
               "--out", str(monitor_out), "--no-video"], expect="3", check=others_monitored, must_name="trial_0002"),
        Probe("batch", "eval over a dataset with one bad trial",
              ["eval", "--task", TASK, "--trials", str(batch), "--models", str(models),
               "--out", str(eval_out), "--quiet"], expect="3", check=eval_written, must_name="trial_0002"),
    ]


def kill_probes(root: Path, data: Path) -> list[Outcome]:
    """SIGKILL at random (seeded) points of monitor and fit: every file at a final path parses afterwards."""
    rng = np.random.default_rng(13)
    outcomes = []
    runs = [("monitor", k, float(t)) for k, t in enumerate(rng.uniform(0.8, 6.0, size=3))]
    runs += [("fit", k, float(t)) for k, t in enumerate(rng.uniform(0.5, 5.0, size=3))]
    for command, k, after in runs:
        out = root / f"killed_{command}_{k}"
        argv = (["monitor", "--task", TASK, "--trial", str(data), "--models",
                 str(root / "models_ok"), "--out", str(out), "--no-video"] if command == "monitor" else
                ["fit", "--task", TASK, "--trials", str(data), "--out", str(out), "--detectors", "expectations,hmm",
                 "--quiet"])
        start = time.perf_counter()
        proc = subprocess.Popen(taskmon_cmd(argv), cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            proc.wait(timeout=after)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGKILL)
        code = proc.wait()
        problem = damaged_files(out)
        if problem is None and command == "fit" and out.exists():
            problem = loads_whole(out)
        probe = Probe("kill", f"SIGKILL during {command} after {after:.1f} s", argv)
        outcomes.append(Outcome(probe, "lost file" if problem else ("ok" if code == 0 else "killed, files whole"),
                                code, time.perf_counter() - start, problem or "every file at a final path parses",
                                problem is None))
    return outcomes


def loads_whole(models_dir: Path) -> str | None:
    """A models folder left by a killed fit is whole (it loads) or not there."""
    done = subprocess.run([sys.executable, "-c", "import sys; from taskmon.pipeline.models import load_models; "
                           "from taskmon.task import load_task; load_models(sys.argv[1], load_task(sys.argv[2]))",
                           str(models_dir), TASK], capture_output=True, text=True)
    return None if done.returncode == 0 else f"{models_dir}: half a models folder ({done.stderr.strip()[-200:]})"


STALL_PROGRAM = """
import json, sys, time
from typing import ClassVar
from taskmon.detectors.contract import Detector, Score
from taskmon.monitor.offline import monitor_trial
from taskmon.task import load_task
from taskmon.trial.layouts import load_trial

class StallingDetector(Detector):
    name: ClassVar[str] = "stalling"
    def score_frame(self, context):
        time.sleep(2.0)  # far beyond the monitor's 100 ms budget
        return Score(0.0)

task = load_task(sys.argv[2])
start = time.perf_counter()
report = monitor_trial(task, [StallingDetector(task)], load_trial(sys.argv[1]), stall_after_ms=100)
print(json.dumps({"stalls": [s.detector for s in report.health.stalls], "degraded": sorted(report.health.degraded),
                  "seconds": time.perf_counter() - start}))
"""


def stall_probe(root: Path, data: Path) -> list[Outcome]:
    """A detector whose score_frame sleeps 2 s under stall_after_ms=100: listed in health.stalls, bounded time."""
    probe = Probe("monitor", "stalling detector (stall_after_ms=100)", ["(python API)"])
    start = time.perf_counter()
    try:
        done = subprocess.run([sys.executable, "-c", STALL_PROGRAM, str(data / "trial_0000"), TASK], cwd=root,
                              capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired:
        return [Outcome(probe, "hang", None, time.perf_counter() - start, "no answer in 60 s", False)]
    seconds = time.perf_counter() - start
    if TRACEBACK in done.stdout + done.stderr or done.returncode != 0:
        tail = [line for line in (done.stdout + done.stderr).splitlines() if line.strip()]
        return [Outcome(probe, "traceback", done.returncode, seconds, tail[-1] if tail else "", False)]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    passed = "stalling" in result["stalls"] and result["seconds"] < 20
    message = (f"{len(result['stalls'])} stalls in health.stalls, isolated: {'stalling' in result['degraded']}, "
               f"monitored in {result['seconds']:.1f} s")
    return [Outcome(probe, "ok" if passed else "silent wrong result", 0, seconds, message, passed)]


# -- the run ----------------------------------------------------------------------------------------------------

def setup(root: Path) -> tuple[Path, Path]:
    data, models = root / "data", root / "models_ok"
    for argv in (["simulate", "--task", TASK, "--trials", "6", "--seed", "0", "--size", "64x48", "--workers", "2",
                  "--json", "--out", str(data)],
                 ["fit", "--task", TASK, "--trials", str(data), "--out", str(models), "--detectors",
                  "expectations,hmm", "--quiet"]):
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
        probes = (yaml_probes(root) + trial_probes(root, data) + more_trial_probes(root, data)
                  + model_probes(root, data, models) + more_model_probes(root, data, models)
                  + bag_probes(root) + more_bag_probes(root) + batch_probes(root, data, models)
                  + folder_probes(root) + pipeline_probes(root, data, models))
        outcomes = ([run_probe(p, root) for p in probes] + concurrent_probe(root) + kill_probes(root, data)
                    + stall_probe(root, data))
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
