"""The live node: ROS 2 topics in over DDS, the monitor on its own worker, diagnostics and verdicts out.

``taskmon live --task T --models M --topics MAPPING.yaml --out DIR`` runs
:class:`LiveNode`:

1. **Topics -> observations** (:class:`LiveAssembler`). The mapping is the
   ``import-bag`` format (:mod:`taskmon.trial.mapping`) and the conversions
   are the bag path's (:mod:`taskmon.trial.messages`): the same field paths,
   stamps, image decoding, gripper thresholds and joint merging. Every
   reading of the clock section is a frame; the other signals give their
   latest reading at or before the frame's time. Messages on different
   topics arrive in any order, so a frame waits until every signal has a
   reading at or after its time, or ``sync_wait_s`` (wall time) at most: a
   frame is never held longer, and a silent topic only makes frames stale.
2. **A bounded queue feeds the monitor** (:class:`taskmon.monitor.worker.MonitorWorker`):
   the DDS thread never waits for the monitor; when the monitor falls behind
   the oldest frames are dropped and counted.
3. **Executions** (:class:`LiveSession`): an execution starts when the
   action graph's start action begins (an action signal going to a start
   action from another action), and ends when the next one starts or the
   node stops (SIGINT / SIGTERM): then ``OUT/execution_NNNN/report.json`` and
   ``report.html`` are written. Times in a report are seconds from the
   execution's first frame.
4. **Publishes** ``/taskmon/diagnostics`` (diagnostic_msgs/DiagnosticArray,
   one per frame: level OK / WARN / ERROR / STALE from the frame verdict,
   key-values for the action, fused score, failure mode, evidence, queue lag
   and dropped frames) and ``/taskmon/verdict`` (std_msgs/String, the JSON of
   the report's action entry at each action end, and an entry per alarm).
   When the clock topic falls silent for ``stale_after_s`` the node publishes
   STALE naming the silent topics, keeps running, and says when they return.
"""

from __future__ import annotations

import bisect
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from taskmon.common import NOMINAL, UNMONITORED, Level
from taskmon.detectors.frames import needs_frames
from taskmon.errors import MappingError
from taskmon.monitor.monitor import DEFAULT_STALE_AFTER_S, FrameVerdict, Monitor
from taskmon.monitor.worker import MonitorWorker
from taskmon.observation import Observation
from taskmon.pipeline.batch import render, write_report
from taskmon.pipeline.models import Models
from taskmon.report.model import Report
from taskmon.task.graph import start_actions
from taskmon.task.model import TaskModel
from taskmon.tracking.timeline import TimelineTracker
from taskmon.trial.mapping import BagMapping, where
from taskmon.trial.messages import FieldMissing, JointMerger, extractor, gripper_state, resolve, stamp_of
from taskmon.trial.trial import GRIPPER, JOINT_POSITIONS, JOINT_VELOCITIES, WRENCH

log = logging.getLogger(__name__)

DIAGNOSTICS_TOPIC = "/taskmon/diagnostics"
VERDICT_TOPIC = "/taskmon/verdict"
#: Message type of each mapping section when the mapping does not say.
DEFAULT_TYPES = {
    "images": "sensor_msgs/msg/Image",
    "joints": "sensor_msgs/msg/JointState",
    "wrench": "geometry_msgs/msg/WrenchStamped",
    "gripper": "std_msgs/msg/Float64",
    "action": "std_msgs/msg/Int32",
    "objects": "vision_msgs/msg/Detection2DArray",
    "camera_pose": "geometry_msgs/msg/PoseStamped",
}
DEFAULT_SYNC_WAIT_S = 0.1
DEFAULT_QUEUE = 32
#: diagnostic_msgs/DiagnosticStatus level of each frame level.
DIAGNOSTIC_LEVELS = {Level.OK: 0, Level.WARN: 1, Level.ERROR: 2, Level.STALE: 3}
#: Longest evidence text in a diagnostic key-value.
SHORT = 160


def section_types(mapping: BagMapping) -> dict[str, str]:
    """Per section, the ROS 2 message type of its topic (the mapping's ``type`` or the section default)."""
    out = {}
    for name, source in mapping.sections().items():
        default = DEFAULT_TYPES[name]
        if name == "gripper" and getattr(source, "joint", None):
            default = "sensor_msgs/msg/JointState"
        out[name] = source.type or default
    return out


def topic_types(mapping: BagMapping) -> dict[str, str]:
    """Topic -> message type; each one shipped (:mod:`taskmon.ros2.msgs`), two sections on one topic agreeing."""
    from taskmon.ros2.msgs import message_type

    topics: dict[str, str] = {}
    for name, msgtype in section_types(mapping).items():
        message_type(msgtype, where(mapping, (name, "type") if mapping.sections()[name].type else (name,)))
        topic = mapping.sections()[name].topic
        if topics.setdefault(topic, msgtype) != msgtype:
            raise MappingError(f"{where(mapping, (name, 'type'))}: topic {topic} is read as {topics[topic]} by "
                               f"another section; give both sections the same type")
    return topics


# -- topics -> observations -----------------------------------------------------------------------


@dataclass
class Frame:
    """One assembled observation (absolute times, seconds) and when its clock message arrived (wall)."""

    observation: Observation
    received: float  # time.monotonic() at the clock message's arrival
    stamp: float  # the clock reading's time (s), as in the message


@dataclass
class _Readings:
    times: list[float] = field(default_factory=list)
    values: list[Any] = field(default_factory=list)

    def add(self, t: float, value: Any) -> None:
        i = bisect.bisect_right(self.times, t)
        if i and self.times[i - 1] == t:  # a repeated timestamp keeps the last reading (as import-bag does)
            self.values[i - 1] = value
            return
        self.times.insert(i, t)
        self.values.insert(i, value)

    def at_or_before(self, t: float) -> tuple[float, Any] | None:
        i = bisect.bisect_right(self.times, t) - 1
        return (self.times[i], self.values[i]) if i >= 0 else None

    def first(self) -> tuple[float, Any] | None:
        return (self.times[0], self.values[0]) if self.times else None

    def latest_time(self) -> float:
        return self.times[-1] if self.times else -math.inf

    def prune(self, before: float) -> None:
        """Forget readings older than the last one at or before ``before`` (it may still be the latest)."""
        i = bisect.bisect_right(self.times, before) - 1
        if i > 0:
            del self.times[:i]
            del self.values[:i]


class LiveAssembler:
    """Messages of the mapping's topics -> :class:`Frame` s on the frame clock (module docstring, step 1).

    ``add(topic, msg, msgtype, receive_time)`` takes one message (receive
    time in seconds: the stamp of messages without a header, as a bag's
    receive time is) and returns the frames now complete; :meth:`release`
    returns frames that waited ``sync_wait_s`` (call it periodically).
    ``with_frames=False`` leaves images out of the observations (when no
    detector looks at them, as offline monitoring does).
    """

    def __init__(self, mapping: BagMapping, sync_wait_s: float = DEFAULT_SYNC_WAIT_S, with_frames: bool = True,
                 wall: Callable[[], float] = time.monotonic, objects: list[str] | tuple[str, ...] = ()) -> None:
        self.mapping = mapping
        # the objects every frame has a box for (NaN while unseen), as object_boxes.json has them offline
        names = mapping.objects.names if mapping.objects is not None and mapping.objects.names else objects
        self.objects = tuple(dict.fromkeys(names))
        self.sync_wait_s = float(sync_wait_s)
        self.with_frames = with_frames
        self.wall = wall
        self.sections = mapping.sections()
        self.clock = mapping.clock_section()
        self.by_topic: dict[str, list[str]] = {}
        for name, source in self.sections.items():
            self.by_topic.setdefault(source.topic, []).append(name)
        self.extract = {name: extractor(name, source) for name, source in self.sections.items()}
        self.readings = {name: _Readings() for name in self.sections}
        joints = mapping.joints
        self.merger = JointMerger(joints.joints) if joints is not None and joints.joints else None
        self._pending: list[tuple[float, float]] = []  # (frame time, arrival)
        self._released = -math.inf
        self.out_of_order = 0  # clock readings older than a frame already released

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.merger.names) if self.merger is not None else ()

    def add(self, topic: str, msg: object, msgtype: str, receive_time: float) -> list[Frame]:
        for name in self.by_topic.get(topic, ()):
            source = self.sections[name]
            try:
                value = self.extract[name](resolve(msg, source.field, msgtype), msgtype)
                if value is None:
                    continue
                t = stamp_of(msg, source, receive_time, msgtype)
            except FieldMissing as exc:
                raise MappingError(f"{where(self.mapping, (name, 'field'))}: {exc}") from None
            if name == "joints":
                value = self._merge(*value)
                if value is None:
                    continue
            elif name == "gripper":
                g = self.mapping.gripper
                assert g is not None
                value = float(gripper_state(np.asarray([value], dtype=np.float64), g.thresholds, g.closed_when)[0])
            elif name == "action":
                value = int(np.rint(value))
            if name == self.clock:
                if t <= self._released:
                    self.out_of_order += 1
                    continue
                bisect.insort(self._pending, (t, self.wall()))
            self.readings[name].add(t, value)
        return self._ready(force=False)

    def release(self) -> list[Frame]:
        """Frames that waited ``sync_wait_s`` for a signal: released with what there is."""
        return self._ready(force=False, waited=True)

    def flush(self) -> list[Frame]:
        """Every pending frame now (the node is stopping)."""
        return self._ready(force=True)

    def _merge(self, names: list[str], pos: np.ndarray, vel: np.ndarray | None,
               eff: np.ndarray | None) -> np.ndarray | None:
        if self.merger is None:  # no joint list: every joint of the first message, in its order
            self.merger = JointMerger(names)
        return self.merger.add(names, pos, vel, eff)

    def _ready(self, force: bool, waited: bool = False) -> list[Frame]:
        out: list[Frame] = []
        now = self.wall()
        while self._pending:
            t, arrived = self._pending[0]
            complete = all(self.readings[name].latest_time() >= t for name in self.sections if name != self.clock)
            if not (complete or force or now - arrived >= self.sync_wait_s):
                break
            self._pending.pop(0)
            self._released = t
            out.append(Frame(self._observation(t), arrived, t))
        if out:
            for r in self.readings.values():
                r.prune(self._released)
        return out

    def _observation(self, t: float) -> Observation:
        obs = Observation(time=t, joint_names=self.joint_names)
        latest = {name: r.at_or_before(t) for name, r in self.readings.items()}
        for name in ("gripper", "action"):  # frames before the first reading take the first (as import-bag)
            if name in latest and latest[name] is None:
                latest[name] = self.readings[name].first()
        images = latest.get("images")
        if images is not None and self.with_frames:
            obs.frame = images[1]
            obs.sensor_times["video"] = images[0]
        joints = latest.get("joints")
        if joints is not None:
            row = joints[1]
            obs.joint_positions = row[0].copy()
            obs.sensor_times[JOINT_POSITIONS] = joints[0]
            if np.isfinite(row[1]).all():
                obs.joint_velocities = row[1].copy()
                obs.sensor_times[JOINT_VELOCITIES] = joints[0]
        wrench = latest.get("wrench")
        if wrench is not None:
            obs.wrench = np.asarray(wrench[1], dtype=np.float64)
            obs.sensor_times[WRENCH] = wrench[0]
        gripper = latest.get("gripper")
        if gripper is not None:
            obs.gripper = gripper[1]
            obs.sensor_times[GRIPPER] = gripper[0]
        action = latest.get("action")
        if action is not None:
            obs.action_id = action[1]
        if "objects" in self.sections:
            seen = latest.get("objects")
            obs.object_boxes = {name: np.full(4, np.nan) for name in self.objects}
            if seen is not None:
                obs.object_boxes.update({k: v.copy() for k, v in seen[1].items()})
        pose = latest.get("camera_pose")
        if pose is not None:
            obs.camera_pose = pose[1].copy()
        return obs


# -- executions and reports -----------------------------------------------------------------------


def _relative(observation: Observation, origin: float) -> Observation:
    observation.time = observation.time - origin
    observation.sensor_times = {k: v - origin for k, v in observation.sensor_times.items()}
    return observation


def short(text: str | None, limit: int = SHORT) -> str:
    text = " ".join((text or "").split())
    return text if len(text) <= limit else text[: limit - 1].rstrip() + "…"


class LiveSession:
    """Executions of the task, one :class:`Monitor` each; reports into ``out`` (module docstring, step 3).

    :meth:`step` takes a :class:`Frame` (absolute times) and returns the
    :class:`FrameVerdict` (times relative to the execution's start).
    ``publish_verdict(dict)`` receives action ends, alarms and execution
    ends; ``publish_frame(verdict, frame)`` every frame. Not thread-safe:
    call it from one thread (the node's worker).
    """

    def __init__(self, task: TaskModel, models: Models, out: str | Path, *,
                 stale_after_s: float = DEFAULT_STALE_AFTER_S, html: bool = True,
                 publish_verdict: Callable[[dict[str, Any]], None] | None = None,
                 health_notes: Callable[[], list[str]] | None = None, **monitor_options: Any) -> None:
        self.task = task
        self.health_notes = health_notes  # node-level lines (drops, lag) for the report ending now
        self.models = models
        self.out = Path(out)
        self.html = html
        self.publish_verdict = publish_verdict
        self.start_ids = {a.id for a in task.actions if a.name in set(start_actions(task))}
        self.monitor = Monitor(task, models.detectors, TimelineTracker(task, models.expected_durations),
                               stale_after_s=stale_after_s, **monitor_options)
        self.with_frames = needs_frames(models.detectors)
        self.executions = 0
        self.reports: list[Path] = []
        self._origin: float | None = None
        self._frames = 0
        self._last_action: int | None = None
        self._actions_seen = 0
        self._alarmed = False
        self._action_key: tuple[Any, ...] | None = None
        self.notes: list[str] = []  # node-level health lines added to each report's warnings
        self.last_verdict: FrameVerdict | None = None

    @property
    def execution(self) -> str:
        return f"execution_{self.executions:04d}"

    def step(self, frame: Frame) -> FrameVerdict:
        obs = frame.observation
        starts = (obs.action_id in self.start_ids and self._last_action is not None
                  and self._last_action not in self.start_ids)
        if self._origin is None or (starts and self._frames):
            if self._origin is not None:
                self.finish()
            self._begin(frame.stamp)
        self._last_action = obs.action_id
        assert self._origin is not None
        obs = _relative(obs, self._origin)
        obs.index = self._frames
        self._frames += 1
        try:
            verdict = self.monitor.step(obs)
        except Exception as exc:  # noqa: BLE001 - a monitoring error is ERROR / unmonitored, never nominal
            message = f"{type(exc).__name__}: {exc}"
            self.monitor.record_error(message)
            log.warning("monitoring error at t = %.2f s: %s", obs.time, message)
            verdict = FrameVerdict(time=obs.time, index=obs.index, action=self.monitor.tracker.update(obs),
                                   level=Level.ERROR, fused=math.nan, scores={}, verdict=UNMONITORED,
                                   explanation=f"monitoring error: {message}")
        self._events(verdict)
        self.last_verdict = verdict
        return verdict

    def _begin(self, stamp: float) -> None:
        self.executions += 1
        self._origin = stamp
        self._frames = 0
        self._actions_seen = 0
        self._alarmed = False
        self._action_key = None
        self.monitor.reset(trial_name=self.execution)
        log.info("%s started", self.execution)

    def _events(self, verdict: FrameVerdict) -> None:
        key = (verdict.action.id, verdict.action.index_in_trial)
        if key != self._action_key:
            self._action_key, self._alarmed = key, False
        actions = self.monitor.actions
        for entry in actions[self._actions_seen:]:
            self._send({**entry.model_dump(mode="json"), "event": "action_end", "execution": self.execution})
        self._actions_seen = len(actions)
        if verdict.failed and not self._alarmed:
            self._alarmed = True
            self._send({"event": "alarm", "execution": self.execution, "name": verdict.action.name,
                        "action_id": verdict.action.id, "verdict": verdict.verdict, "onset": verdict.onset,
                        "time": verdict.time, "level": str(verdict.level),
                        "explanation": verdict.explanation or ""})

    def _send(self, message: dict[str, Any]) -> None:
        if self.publish_verdict is not None:
            self.publish_verdict(message)

    def finish(self) -> Report | None:
        """End the open execution: its report, written to ``out/execution_NNNN/``; None when none is open."""
        if self._origin is None:
            return None
        report = self.monitor.finish()
        self._events_after_finish()
        if self.health_notes is not None:
            self.notes.extend(self.health_notes())
        report.health.warnings.extend(dict.fromkeys(self.notes))
        self.notes = []
        folder = self.out / self.execution
        folder.mkdir(parents=True, exist_ok=True)
        write_report(report, folder)
        if self.html:
            for problem in render(report, None, folder, html=True, video=False):  # type: ignore[arg-type]
                log.warning(problem)
        self.reports.append(folder / "report.json")
        self._send({"event": "execution_end", "execution": self.execution, "verdict": report.verdict,
                    "failed_action": report.failed_action, "onset": report.onset, "summary": report.summary,
                    "report": str(folder / "report.json")})
        log.info("%s: %s; report in %s", self.execution, report.verdict, folder)
        self._origin = None
        self._last_action = None
        return report

    def _events_after_finish(self) -> None:
        for entry in self.monitor.actions[self._actions_seen:]:
            self._send({**entry.model_dump(mode="json"), "event": "action_end", "execution": self.execution})
        self._actions_seen = len(self.monitor.actions)


# -- the node -------------------------------------------------------------------------------------


def diagnostic_values(verdict: FrameVerdict, execution: str, lag_ms: float, dropped: int,
                      stale_topics: list[str]) -> list[tuple[str, str]]:
    fused = verdict.fused
    mode = verdict.verdict if verdict.failed else ""
    evidence = short(verdict.explanation) if verdict.failed else ""
    return [("execution", execution), ("action", verdict.action.name or ""), ("verdict", verdict.verdict),
            ("fused_score", "" if fused != fused else f"{fused:.4f}"), ("alarm", str(verdict.alarm).lower()),
            ("failure_mode", mode), ("evidence", evidence), ("time", f"{verdict.time:.4f}"),
            ("queue_lag_ms", f"{lag_ms:.1f}"), ("dropped_frames", str(dropped)),
            ("stale_inputs", ",".join(verdict.stale_inputs)), ("stale_topics", ",".join(stale_topics))]


class LiveNode:
    """Subscribes to the mapping's topics and runs a :class:`LiveSession` on a :class:`MonitorWorker`.

    :meth:`spin` runs until :meth:`stop` (the CLI calls it from SIGINT /
    SIGTERM), then writes the open execution's report.
    """

    def __init__(self, task: TaskModel, models: Models, mapping: BagMapping, out: str | Path, *,
                 domain: int | None = None, stale_after_s: float = DEFAULT_STALE_AFTER_S,
                 sync_wait_s: float = DEFAULT_SYNC_WAIT_S, queue: int = DEFAULT_QUEUE, reliable: bool = False,
                 html: bool = True, **monitor_options: Any) -> None:
        from taskmon.ros2 import msgs
        from taskmon.ros2.dds import Participant

        self.mapping = mapping
        self.stale_after_s = float(stale_after_s)
        self.types = topic_types(mapping)
        self.session = LiveSession(task, models, out, stale_after_s=stale_after_s, html=html,
                                   publish_verdict=self._publish_verdict, health_notes=self._health_notes,
                                   **monitor_options)
        self._dropped_reported = 0
        known = [o for o in task.objects if o != "end_effector"] if getattr(task, "objects", None) else []
        self.assembler = LiveAssembler(mapping, sync_wait_s, with_frames=self.session.with_frames, objects=known)
        self.participant = Participant(domain)
        # the DDS thread takes samples as they come; the reader's history only covers its hiccups (images
        # are big, so fewer of them)
        self.readers = {topic: self.participant.reader(topic, msgs.message_type(msgtype), reliable=reliable,
                                                       depth=200 if "Image" in msgtype else 2000)
                        for topic, msgtype in self.types.items()}
        self.diagnostics = self.participant.writer(DIAGNOSTICS_TOPIC, msgs.DiagnosticArray, depth=50)
        self.verdicts = self.participant.writer(VERDICT_TOPIC, msgs.String, depth=200)
        self.worker = MonitorWorker(self.session.step, maxsize=queue, on_result=self._published,
                                    name="taskmon-live")
        self.task = task
        self._stop = threading.Event()
        self._last_heard: dict[str, float] = {}
        self._silent: set[str] = set()
        self._last_frame: float | None = None
        self._stale_sent = 0.0
        self.frames_in = 0
        self.messages = 0

    # -- publishing
    def _publish_verdict(self, message: dict[str, Any]) -> None:
        from taskmon.ros2.msgs import String

        self.verdicts.write(String(data=json.dumps(message)))

    def _status(self, level: int, message: str, values: list[tuple[str, str]], stamp: float,
                hardware_id: str) -> None:
        from taskmon.ros2 import msgs

        status = msgs.DiagnosticStatus(level=level, name=f"taskmon: {self.task.task}", message=message,
                                       hardware_id=hardware_id,
                                       values=[msgs.KeyValue(key=k, value=v) for k, v in values])
        self.diagnostics.write(msgs.DiagnosticArray(header=msgs.Header(stamp=msgs.stamp(stamp)), status=[status]))

    def _published(self, frame: Frame, verdict: FrameVerdict) -> None:
        silent = sorted(self._silent)
        stale_topics = sorted({self.mapping.sections()[m].topic for m in self._modalities(verdict.stale_inputs)}
                              | set(silent))
        values = diagnostic_values(verdict, self.session.execution, self.worker.lag_s * 1000.0,
                                   self.worker.dropped, stale_topics)
        level = DIAGNOSTIC_LEVELS.get(verdict.level, 2)
        action = verdict.action.name or "no action"
        if verdict.failed:
            message = short(f"{verdict.verdict} during '{action}'", 80)
        elif verdict.level == Level.STALE:
            message = "stale inputs: " + (", ".join(stale_topics) or ", ".join(verdict.stale_inputs))
        else:
            message = f"{action}: {verdict.level}"
        self._status(level, message, values, frame.stamp, self.session.execution)

    @staticmethod
    def _modalities(stale_inputs: tuple[str, ...]) -> list[str]:
        names = {"video": "images", "joints": "joints", "wrench": "wrench", "gripper": "gripper"}
        return [names[m] for m in stale_inputs if m in names]

    # -- the loop
    def stop(self) -> None:
        self._stop.set()

    def spin(self, poll_s: float = 0.01) -> list[Path]:
        """Receive until :meth:`stop`; returns the report files written."""
        from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
        from cyclonedds.util import duration

        waitset = WaitSet(self.participant.dp)
        mask = SampleState.Any | ViewState.Any | InstanceState.Any
        for reader in self.readers.values():
            waitset.attach(ReadCondition(reader, mask))
        try:
            while not self._stop.is_set():
                waitset.wait(duration(seconds=poll_s))
                now = time.monotonic()
                for topic, reader in self.readers.items():
                    for sample in reader.take(N=64):
                        if sample is None or not hasattr(sample, "__idl__"):
                            continue
                        self.messages += 1
                        self._heard(topic, now)
                        self._submit(self.assembler.add(topic, sample, self.types[topic], time.time()))
                self._submit(self.assembler.release())
                self._watch(now)
            self._submit(self.assembler.flush())
        finally:
            self.close()
        return list(self.session.reports)

    def _submit(self, frames: list[Frame]) -> None:
        for frame in frames:
            self.frames_in += 1
            self._last_frame = frame.received
            self.worker.submit(frame)

    def _heard(self, topic: str, now: float) -> None:
        self._last_heard[topic] = now
        if topic in self._silent:
            self._silent.discard(topic)
            log.info("topic %s is back", topic)

    def _watch(self, now: float) -> None:
        """Topics silent for longer than stale_after_s; STALE diagnostics while the clock topic is silent."""
        for topic in self.types:
            heard = self._last_heard.get(topic)
            if heard is not None and now - heard > self.stale_after_s and topic not in self._silent:
                self._silent.add(topic)
                log.warning("topic %s silent for %.1f s", topic, now - heard)
                self.session.notes.append(f"live: topic {topic} fell silent (more than {self.stale_after_s:g} s "
                                          f"without a message)")
        clock_topic = self.mapping.sections()[self.mapping.clock_section()].topic
        if clock_topic in self._silent and now - self._stale_sent >= self.stale_after_s / 2:
            self._stale_sent = now
            silent = sorted(self._silent)
            last = self.session.last_verdict
            values = [("execution", self.session.execution), ("action", last.action.name or "" if last else ""),
                      ("verdict", last.verdict if last else NOMINAL), ("stale_topics", ",".join(silent)),
                      ("queue_lag_ms", f"{self.worker.lag_s * 1000.0:.1f}"),
                      ("dropped_frames", str(self.worker.dropped))]
            self._status(3, "no frames: silent topics " + ", ".join(silent), values, time.time(),
                         self.session.execution)

    def _health_notes(self) -> list[str]:
        """Frames dropped since the last report (called on the worker thread when an execution ends)."""
        dropped, self._dropped_reported = self.worker.dropped - self._dropped_reported, self.worker.dropped
        if not dropped:
            return []
        return [f"live: {dropped} frames dropped (the monitor fell behind; queue of {self.worker.maxsize}); "
                f"max queue lag so far {self.worker.max_lag_s * 1000.0:.0f} ms"]

    def close(self) -> None:
        """Monitor what is queued, write the open execution's report, stop the worker."""
        try:
            self.worker.drain(30.0)
            if self.assembler.out_of_order:
                self.session.notes.append(f"live: {self.assembler.out_of_order} clock messages arrived older than "
                                          f"a frame already monitored and were skipped")
            self.worker.call(self.session.finish, timeout_s=60.0)
        finally:
            self.worker.close(5.0)

    def summary(self) -> str:
        return (f"{self.messages} messages, {self.frames_in} frames, {self.worker.dropped} dropped, "
                f"{self.session.executions} executions, max queue lag {self.worker.max_lag_s * 1000.0:.0f} ms")

