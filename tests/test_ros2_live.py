"""End to end over real DDS on the loopback interface: `taskmon replay` -> `taskmon live` -> diagnostics.

A CycloneDDS configuration selects ``lo``, no multicast and 127.0.0.1 as the
unicast peer; every test uses its own domain id. ``taskmon live`` runs as a
process of its own (signals, report on SIGTERM); the listener in this process
subscribes to /taskmon/diagnostics and /taskmon/verdict. The reference is what
``taskmon monitor`` computes on the same trial (the pipeline's
``monitor_trial`` with the fitted models, its per-frame verdicts included).
Skips without cyclonedds; the BIRL bag test skips without the real fixtures.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("cyclonedds")
pytestmark = pytest.mark.slow

from taskmon.cli import main  # noqa: E402
from taskmon.monitor.offline import monitor_trial  # noqa: E402
from taskmon.pipeline.models import load_models  # noqa: E402
from taskmon.report.model import Report  # noqa: E402
from taskmon.ros2.dds import loopback_config  # noqa: E402
from taskmon.ros2.live import DIAGNOSTIC_LEVELS, DIAGNOSTICS_TOPIC, VERDICT_TOPIC  # noqa: E402
from taskmon.task import load_task  # noqa: E402
from taskmon.trial.layouts import load_trial  # noqa: E402

WAIT = 180.0  # generous: two shared cores, processes that import torch


def _domain(offset: int) -> int:
    return 120 + (os.getpid() * 7 + offset) % 100


@pytest.fixture(scope="module")
def dds_env():
    saved = os.environ.get("CYCLONEDDS_URI")
    os.environ["CYCLONEDDS_URI"] = loopback_config()
    yield {**os.environ}
    if saved is None:
        os.environ.pop("CYCLONEDDS_URI", None)
    else:
        os.environ["CYCLONEDDS_URI"] = saved


class Listener:
    """Collects /taskmon/diagnostics (level and key-values) and /taskmon/verdict (JSON) on a thread."""

    def __init__(self, domain: int) -> None:
        from taskmon.ros2 import msgs
        from taskmon.ros2.dds import Participant

        self.participant = Participant(domain)
        self.diag = self.participant.reader(DIAGNOSTICS_TOPIC, msgs.DiagnosticArray, reliable=True, depth=5000)
        self.verd = self.participant.reader(VERDICT_TOPIC, msgs.String, reliable=True, depth=1000)
        self.diagnostics: list[tuple[int, dict[str, str], str]] = []
        self.verdicts: list[dict] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            got = False
            for array in self.diag.take(N=500):
                if hasattr(array, "status"):
                    for s in array.status:
                        self.diagnostics.append((s.level, {kv.key: kv.value for kv in s.values}, s.message))
                    got = True
            for s in self.verd.take(N=500):
                if hasattr(s, "data"):
                    self.verdicts.append(json.loads(s.data))
                    got = True
            if not got:
                time.sleep(0.01)

    def wait_for(self, predicate, timeout: float = WAIT, what: str = "") -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return
            time.sleep(0.05)
        raise AssertionError(f"timed out waiting for {what}; last diagnostics: {self.diagnostics[-3:]}")

    def frames(self, execution: str) -> list[tuple[int, dict[str, str], str]]:
        return [d for d in self.diagnostics if d[1].get("execution") == execution and "time" in d[1]]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)


def _live(task: str, models: Path, topics: str, out: Path, domain: int, env: dict) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "taskmon", "live", "--task", task, "--models", str(models),
                             "--topics", topics, "--out", str(out), "--domain", str(domain), "--reliable",
                             "--no-html", "--stale-after", "0.5",
                             "--queue", "100000"],  # a loaded machine may be slower than real time: no drops
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _replay(source: Path, topics: str, domain: int, env: dict, rate: float, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "taskmon", "replay", str(source), "--topics", topics,
                             "--domain", str(domain), "--rate", str(rate), "--wait", str(WAIT), *extra],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _stop(process: subprocess.Popen, sig: int = signal.SIGTERM) -> tuple[int, str, str]:
    if process.poll() is None:
        process.send_signal(sig)
    out, err = process.communicate(timeout=WAIT)
    return process.returncode, out, err


def _offline(task_name: str, models_dir: Path, trial) -> tuple[Report, list[int]]:
    """What `taskmon monitor` computes on the trial: the report and each frame's diagnostic level."""
    task = load_task(task_name)
    models = load_models(models_dir, task)
    levels: list[int] = []
    report = monitor_trial(task, models.detectors, trial, expected_durations=models.expected_durations,
                           on_frame=lambda v: levels.append(DIAGNOSTIC_LEVELS[v.level]))
    return report, levels


def _actions(report: Report) -> list[tuple]:
    return [(a.name, a.verdict, a.start_frame, a.end_frame, None if a.onset is None else round(a.onset, 4))
            for a in report.actions]


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    simulator = pytest.importorskip("taskmon.simulator")
    root = tmp_path_factory.mktemp("ros2_live")
    simulator.simulate_dataset("bookshelf_place", 10, 3, root / "data", size=(64, 48), workers=1, progress=False)
    assert main(["-q", "fit", "--task", "bookshelf_place", "--trials", str(root / "data"), "--out",
                 str(root / "models"), "--detectors", "expectations"]) == 0
    return root


def test_replayed_simulated_trial_gives_the_offline_verdicts_then_a_killed_replayer_gives_stale_and_a_report(
        sim, dds_env):
    domain = _domain(1)
    failed, nominal = sim / "data" / "trial_0006", sim / "data" / "trial_0003"
    reference, levels = _offline("bookshelf_place", sim / "models", load_trial(failed))
    assert reference.verdict == "book_dropped"  # simulator ground truth, seen offline: the live run must agree
    listener = Listener(domain)
    live = _live("bookshelf_place", sim / "models", "taskmon_trial", sim / "out", domain, dds_env)
    try:
        replay = _replay(failed, "taskmon_trial", domain, dds_env, 2.0)
        code = replay.wait(WAIT)
        out, err = replay.communicate()
        assert code == 0, err
        assert "replay: trial_0006:" in out
        listener.wait_for(lambda: len(listener.frames("execution_0001")) >= len(levels), what="every frame")
        # kill a second replay mid-trial: frames stop, the node says STALE and which topics, and keeps going
        second = _replay(nominal, "taskmon_trial", domain, dds_env, 1.0)
        listener.wait_for(lambda: len(listener.frames("execution_0002")) >= 30, what="frames of the 2nd execution")
        second.kill()
        second.communicate(timeout=WAIT)
        listener.wait_for(lambda: any(d[0] == 3 and "/camera/image_raw" in d[1].get("stale_topics", "")
                                      and "time" not in d[1] and d[1]["execution"] == "execution_0002"
                                      and "no frames: silent topics" in d[2] for d in listener.diagnostics),
                          what="STALE")
        assert live.poll() is None  # still running
    finally:
        code, out, err = _stop(live)
        listener.close()
    assert code == 0, err
    assert "topic /camera/image_raw silent" in err
    report = Report.model_validate(json.loads((sim / "out" / "execution_0001" / "report.json").read_text()))
    assert _actions(report) == _actions(reference)
    assert report.verdict == reference.verdict == "book_dropped"
    assert [d[0] for d in listener.frames("execution_0001")] == levels  # frame by frame, the offline levels
    assert 2 in levels and 0 in levels
    ends = [v for v in listener.verdicts if v["event"] == "action_end" and v["execution"] == "execution_0001"]
    assert [(v["name"], v["verdict"]) for v in ends] == [(a.name, a.verdict) for a in reference.actions]
    alarms = [v for v in listener.verdicts if v["event"] == "alarm" and v["execution"] == "execution_0001"]
    assert alarms and alarms[0]["verdict"] == "book_dropped" and alarms[0]["name"] == "approach"
    first = listener.frames("execution_0001")[-1][1]
    assert first["dropped_frames"] == "0" and float(first["queue_lag_ms"]) >= 0
    # the interrupted execution: a report of the frames it had, written on SIGTERM
    partial = Report.model_validate(json.loads((sim / "out" / "execution_0002" / "report.json").read_text()))
    assert 30 <= partial.health.frames < load_trial(nominal).n_frames
    assert any("/camera/image_raw fell silent" in w for w in partial.health.warnings)


def test_a_verdict_that_rests_on_object_boxes_is_the_offline_one_live(sim, dds_env):
    """trial_0001: the book falls after the release, seen only in its box (an object expectation of retract)."""
    trial = load_trial(sim / "data" / "trial_0001")
    assert trial.labels.outcome_name == "book_falls"  # simulator ground truth
    reference, _ = _offline("bookshelf_place", sim / "models", trial)
    blind = load_trial(sim / "data" / "trial_0001")
    blind.object_boxes, blind.camera_poses = {}, None
    without, _ = _offline("bookshelf_place", sim / "models", blind)
    assert reference.verdict == "book_falls" and without.verdict == "nominal"  # the boxes decide it
    domain = _domain(3)
    listener = Listener(domain)
    live = _live("bookshelf_place", sim / "models", "taskmon_trial", sim / "out_boxes", domain, dds_env)
    try:
        replay = _replay(sim / "data" / "trial_0001", "taskmon_trial", domain, dds_env, 2.0)
        code = replay.wait(WAIT)
        assert code == 0, replay.communicate()[1]
        listener.wait_for(lambda: len(listener.frames("execution_0001")) >= trial.n_frames, what="every frame")
    finally:
        code, _, err = _stop(live)
        listener.close()
    assert code == 0, err
    report_file = sim / "out_boxes" / "execution_0001" / "report.json"
    report = Report.model_validate(json.loads(report_file.read_text()))
    assert report.health.frames == trial.n_frames
    assert [(a.name, a.verdict) for a in report.actions] == [(a.name, a.verdict) for a in reference.actions]
    assert _actions(report) == _actions(reference)
    assert report.verdict == "book_falls"


def test_a_birl_bag_replayed_into_live_gives_the_offline_verdicts(real_fixtures, dds_env, tmp_path):
    pytest.importorskip("rosbags")
    from taskmon.trial.bags import import_bag, load_mapping
    from taskmon.trial.native import write_trial

    folder = real_fixtures / "birl_baxter_pick_place"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    data = tmp_path / "data"
    names = []
    for bag in sorted((folder / "nominal").glob("day2_*.bag"))[:4]:
        trial = import_bag(bag, load_mapping("birl_baxter"), outcome=0).trial
        trial.name = bag.stem
        write_trial(trial, data / bag.stem)
        names.append(bag.stem)
    (data / "split.json").write_text(json.dumps({"train": names[:3], "val": names[3:], "test": []}))
    assert main(["-q", "fit", "--task", "birl_pick_place", "--trials", str(data), "--out", str(tmp_path / "models"),
                 "--detectors", "expectations"]) == 0
    bag = folder / "anomalous" / "day1_A02_collision_on_hand.bag"
    trial = import_bag(bag, load_mapping("birl_baxter"), outcome=1).trial
    reference, levels = _offline("birl_pick_place", tmp_path / "models", trial)
    domain = _domain(2)
    listener = Listener(domain)
    live = _live("birl_pick_place", tmp_path / "models", "taskmon_trial_sensors", tmp_path / "out", domain, dds_env)
    try:
        replay = _replay(bag, "taskmon_trial_sensors", domain, dds_env, 1.0, "--bag-mapping", "birl_baxter")
        assert replay.wait(WAIT) == 0, replay.communicate()[1]
        listener.wait_for(lambda: sum(len(listener.frames(f"execution_000{i}")) for i in (1, 2)) >= len(levels),
                          what="every frame")
    finally:
        code, out, err = _stop(live)
        listener.close()
    assert code == 0, err
    # the bag ends back in idle, the graph's start action: live, that begins a second execution
    assert reference.actions[0].name == reference.actions[-1].name == "idle"
    first = Report.model_validate(json.loads((tmp_path / "out" / "execution_0001" / "report.json").read_text()))
    second = Report.model_validate(json.loads((tmp_path / "out" / "execution_0002" / "report.json").read_text()))
    assert first.health.frames + second.health.frames == trial.n_frames
    assert _actions(first) == _actions(reference)[:-1]
    assert [a.name for a in second.actions] == ["idle"]
    assert [d[0] for d in listener.frames("execution_0001")] == levels[: first.health.frames]
    assert all(d[1]["dropped_frames"] == "0" for d in listener.frames("execution_0001"))
