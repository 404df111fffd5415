"""Publish-to-diagnostic latency of ``taskmon live`` over real DDS on the loopback interface, with drops.

Two runs, each: ``taskmon live`` in its own process; this process replays a
trial (``taskmon.ros2.replay.Replayer``, recorded speed) and listens to
``/taskmon/diagnostics``. The latency of a frame is the wall time from
publishing its clock message (the image, or the action signal without
video) to receiving its DiagnosticArray (same machine, same clock). The
per-action verdicts of the live report are compared with ``monitor_trial``
(what ``taskmon monitor`` computes) on the same trial.

- **video**: a simulated bookshelf_place trial with video at 30 Hz,
  expectations + motion_expectation: the first test trial (failed ones first)
  whose offline verdicts change without its object boxes and camera poses
  (``verdict_rests_on_boxes``), published with them (``taskmon_trial``:
  Detection2DArray, PoseStamped);
- **birl**: the real BIRL bag ``day1_A02_collision_on_hand`` (action clock,
  about 100 Hz), expectations + hmm (skipped when ../shared/fixtures/real is
  absent).

    python benchmarks/live_latency.py           # full: 320 x 240 video, 12 + trials, the whole bag
    python benchmarks/live_latency.py --quick   # under 3 minutes: 160 x 120, fewer trials, bag cut to 15 s

Last line: ``live: verdicts equal offline: yes|no; p95 latency <ms> ms; drops <n>`` (worst of the runs).
Target: p95 below 100 ms on 2 cores with no drops at 30 Hz.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
REAL = REPO.parent / "shared" / "fixtures" / "real" / "birl_baxter_pick_place"


def _cut(trial, seconds: float):
    """The first ``seconds`` of a trial (frames and every stream), for --quick."""
    from taskmon.trial.trial import FrameSource, Stream

    n = int(np.searchsorted(trial.frame_times, trial.frame_times[0] + seconds, side="right"))
    end = trial.frame_times[n - 1]
    trial.frame_times = trial.frame_times[:n]
    if trial.frames is not None:
        trial.frames = FrameSource.from_array(np.stack([trial.frames[i] for i in range(n)]))
    if trial.actions is not None:
        trial.actions = trial.actions[:n]
    for name, s in list(trial.streams.items()):
        keep = s.times <= end
        trial.streams[name] = Stream(s.times[keep], s.values[keep], s.names)
    return trial


def box_dependent(task_name: str, models_dir: Path, data: Path, names: list[str]):
    """The first trial (failed ones first) whose offline per-action verdicts change without its object boxes
    and camera poses, with that flag; else the first trial and False."""
    from taskmon.monitor.offline import monitor_trial
    from taskmon.pipeline.models import load_models
    from taskmon.task import load_task
    from taskmon.trial.layouts import load_trial

    task = load_task(task_name)
    models = load_models(models_dir, task)
    trials = [load_trial(data / n) for n in names]
    for trial in sorted(trials, key=lambda t: (t.labels.outcome_name in (None, "nominal"), t.name)):
        verdicts = []
        for blind in (False, True):
            t = load_trial(trial.path)
            if blind:
                t.object_boxes, t.camera_poses = {}, None
            report = monitor_trial(task, models.detectors, t, expected_durations=models.expected_durations)
            verdicts.append([(a.name, a.verdict) for a in report.actions])
        if verdicts[0] != verdicts[1]:
            return trial, True
    return trials[0], False


def run_one(label: str, task_name: str, models_dir: Path, trial, topics: str, domain: int, out: Path) -> dict:
    from taskmon.monitor.offline import monitor_trial
    from taskmon.pipeline.models import load_models
    from taskmon.report.model import Report
    from taskmon.ros2 import msgs
    from taskmon.ros2.dds import Participant
    from taskmon.ros2.live import DIAGNOSTICS_TOPIC
    from taskmon.ros2.replay import Replayer
    from taskmon.task import load_task
    from taskmon.trial.mapping import load_mapping

    task = load_task(task_name)
    models = load_models(models_dir, task)
    reference = monitor_trial(task, models.detectors, trial, expected_durations=models.expected_durations)
    live = subprocess.Popen([sys.executable, "-m", "taskmon", "-q", "live", "--task", task_name, "--models",
                             str(models_dir), "--topics", topics, "--out", str(out), "--domain", str(domain),
                             "--reliable", "--no-html"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    mapping = load_mapping(topics)
    clock_topic = mapping.sections()[mapping.clock_section()].topic
    sent: dict[int, float] = {}
    received: dict[int, float] = {}
    participant = Participant(domain)
    reader = participant.reader(DIAGNOSTICS_TOPIC, msgs.DiagnosticArray, reliable=True, depth=5000)
    stop = threading.Event()
    dropped = [0]

    def listen() -> None:
        while not stop.is_set():
            got = reader.take(N=500)
            now = time.time()
            for array in got:
                if not hasattr(array, "status"):
                    continue
                values = {kv.key: kv.value for s in array.status for kv in s.values}
                if "time" in values:  # a frame's diagnostic (not a silent-topic notice)
                    key = array.header.stamp.sec * 1_000_000_000 + array.header.stamp.nanosec
                    received.setdefault(key, now)
                    dropped[0] = max(dropped[0], int(values.get("dropped_frames", "0")))
            if not got:
                time.sleep(0.002)

    listener = threading.Thread(target=listen, daemon=True)
    listener.start()
    replayer = Replayer(trial, mapping, domain=domain, rate=1.0, wait_s=300.0)

    def on_publish(event, stamp: float, wall: float) -> None:
        if event.topic == clock_topic:
            t = msgs.stamp(stamp)
            sent[t.sec * 1_000_000_000 + t.nanosec] = wall

    replayer.on_publish = on_publish
    replayer.run()
    deadline = time.monotonic() + 60
    while len(received) < len(sent) - dropped[0] and time.monotonic() < deadline:
        time.sleep(0.1)
    live.send_signal(signal.SIGTERM)
    _, err = live.communicate(timeout=300)
    stop.set()
    listener.join(5)
    # stamps come back through a float of seconds (~0.2 us off): match each diagnostic to the nearest frame
    keys = np.array(sorted(sent), dtype=np.int64)
    latencies_list = []
    for k, at in received.items():
        i = int(np.clip(np.searchsorted(keys, k), 1, len(keys) - 1))
        j = i if abs(keys[i] - k) < abs(keys[i - 1] - k) else i - 1
        if abs(int(keys[j]) - k) < 100_000:  # 0.1 ms
            latencies_list.append((at - sent[int(keys[j])]) * 1000.0)
    latencies = np.array(latencies_list)
    reports = sorted(out.glob("execution_*/report.json"))
    live_actions = [(a.name, a.verdict) for r in reports
                    for a in Report.model_validate(json.loads(r.read_text())).actions]
    # an execution starts at the start action: a trial that returns to it splits there
    equal = live_actions == [(a.name, a.verdict) for a in reference.actions]
    rate = (len(trial.frame_times) - 1) / max(trial.frame_times[-1] - trial.frame_times[0], 1e-9)
    result = {"run": label, "frames": len(sent), "diagnostics": len(received), "rate_hz": round(rate, 1),
              "p50_ms": round(float(np.percentile(latencies, 50)), 2) if len(latencies) else None,
              "p95_ms": round(float(np.percentile(latencies, 95)), 2) if len(latencies) else None,
              "max_ms": round(float(latencies.max()), 2) if len(latencies) else None,
              "drops": dropped[0] + (len(sent) - len(received) - dropped[0] if len(received) < len(sent) else 0),
              "verdicts_equal": equal, "live_rc": live.returncode}
    if live.returncode != 0:
        result["live_stderr"] = err[-2000:]
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="small images, fewer trials, the bag cut to 15 s")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    parser.add_argument("--keep", type=Path, default=None, help="work folder to keep (default: a temporary one)")
    args = parser.parse_args()
    from taskmon.cli import main as taskmon
    from taskmon.ros2.dds import loopback_config

    os.environ.setdefault("CYCLONEDDS_URI", loopback_config())
    work = args.keep or Path(tempfile.mkdtemp(prefix="live_latency_"))
    work.mkdir(parents=True, exist_ok=True)
    size, trials = ("160x120", 12) if args.quick else ("320x240", 16)
    results = []
    started = time.monotonic()
    data = work / "sim"
    if not (data / "split.json").exists():
        taskmon(["-q", "simulate", "--task", "bookshelf_place", "--trials", str(trials), "--seed", "5",
                 "--size", size, "--failure-rate", "0.25", "--out", str(data), "--force"])
    if not (work / "sim_models" / "models.json").exists():
        taskmon(["-q", "fit", "--task", "bookshelf_place", "--trials", str(data), "--out", str(work / "sim_models"),
                 "--detectors", "expectations,motion_expectation", "--force"])
    split = json.loads((data / "split.json").read_text())
    # a test trial whose verdict rests on its object boxes (and camera poses): what live must now carry
    trial, rests = box_dependent("bookshelf_place", work / "sim_models", data, split["test"])
    results.append(run_one("video", "bookshelf_place", work / "sim_models", trial, "taskmon_trial",
                           150 + os.getpid() % 40, work / "out_video"))
    results[-1].update(trial=trial.name, outcome=trial.labels.outcome_name, verdict_rests_on_boxes=rests)
    print(json.dumps(results[-1]), flush=True)
    if REAL.is_dir():
        from taskmon.trial.bags import import_bag, load_mapping
        from taskmon.trial.native import write_trial

        bags = work / "birl"
        nominal = sorted((REAL / "nominal").glob("day2_*.bag"))[: 3 if args.quick else 8]
        if not (bags / "split.json").exists():
            names = []
            for bag in nominal:
                t = import_bag(bag, load_mapping("birl_baxter"), outcome=0).trial
                t.name = bag.stem
                write_trial(t, bags / bag.stem, replace=True)
                names.append(bag.stem)
            (bags / "split.json").write_text(json.dumps({"train": names[:-1], "val": names[-1:], "test": []}))
        if not (work / "birl_models" / "models.json").exists():
            taskmon(["-q", "fit", "--task", "birl_pick_place", "--trials", str(bags), "--out",
                     str(work / "birl_models"), "--detectors", "expectations,hmm", "--force"])
        bag_trial = import_bag(REAL / "anomalous" / "day1_A02_collision_on_hand.bag", load_mapping("birl_baxter"),
                               outcome=1).trial
        if args.quick:
            bag_trial = _cut(bag_trial, 15.0)
        results.append(run_one("birl", "birl_pick_place", work / "birl_models", bag_trial, "taskmon_trial_sensors",
                               200 + os.getpid() % 30, work / "out_birl"))
        print(json.dumps(results[-1]), flush=True)
    else:
        print(f"birl: skipped ({REAL} absent)")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    equal = all(r["verdicts_equal"] for r in results)
    p95 = max((r["p95_ms"] for r in results if r["p95_ms"] is not None), default=float("nan"))
    drops = sum(r["drops"] for r in results)
    print(f"({time.monotonic() - started:.0f} s, work folder {work})")
    print(f"live: verdicts equal offline: {'yes' if equal else 'no'}; p95 latency {p95:.1f} ms; drops {drops}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
