"""Action scopes in py_trees trees, the tree tracker, and the monitor guard's switch to recovery."""

from __future__ import annotations

import py_trees
import pytest
from py_trees.common import ParallelPolicy, Status
from taskmon_plugins.expectations import ExpectationDetector

from taskmon.detectors.contract import Detector
from taskmon.errors import TaskModelError
from taskmon.monitor.monitor import Monitor
from taskmon.observation import Observation
from taskmon.task.model import TaskModel
from taskmon.tracking.behaviour_tree import ActionScope, BehaviourTreeTracker
from taskmon.tracking.guard import MonitorGuard


def toy_task() -> TaskModel:
    return TaskModel.model_validate({
        "schema_version": 1, "task": "fetch", "robot": {"name": "toy", "urdf": "bundled:mobile_manipulator"},
        "modalities": ["gripper"],
        "actions": [
            {"id": 0, "name": "approach"},
            {"id": 1, "name": "grasp"},
            {"id": 2, "name": "carry", "expectations": [{"name": "holding", "signal": "gripper", "above": 0.25}]},
            {"id": 3, "name": "look"},
        ],
        "action_graph": {"edges": [["approach", "grasp"], ["grasp", "carry"], ["carry", "look"],
                                   ["approach", "look"], ["look", "carry"]]},
        "failure_modes": [{"name": "drop", "class_id": 1, "actions": ["carry"], "description": "the object fell",
                           "recovery": "pick the object up again", "signatures": ["holding"]}],
        "detectors": [{"type": "expectations"}],
    })


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


class Steps(py_trees.behaviour.Behaviour):
    """RUNNING for ``ticks - 1`` ticks, then ``final``; counts its own ticks."""

    def __init__(self, name: str, ticks: int, final: Status = Status.SUCCESS, on_tick=None) -> None:
        super().__init__(name)
        self.ticks, self.final, self.on_tick = ticks, final, on_tick
        self.count = 0

    def initialise(self) -> None:
        self.count = 0

    def update(self) -> Status:
        self.count += 1
        if self.on_tick:
            self.on_tick(self.count)
        return self.final if self.count >= self.ticks else Status.RUNNING


def tick_and_track(root, tracker, clock, ticks: int, dt: float = 0.1):
    states = []
    for i in range(ticks):
        clock.t = i * dt
        root.tick_once()
        states.append(tracker.update(Observation(time=clock.t, index=i)))
    return states


def test_scopes_under_parallel_report_the_latest_started_and_record_both():
    clock = Clock()
    tracker = BehaviourTreeTracker(toy_task(), clock=clock)
    carry = ActionScope(Steps("drive", 4), "carry", tracker)
    look = ActionScope(Steps("pan", 2), "look", tracker)
    root = py_trees.composites.Parallel("both", policy=ParallelPolicy.SuccessOnAll(synchronise=True),
                                        children=[carry, look])
    states = tick_and_track(root, tracker, clock, 4)
    # look (started after carry) is current while it runs; it ends on the 2nd tick, carry remains
    assert [s.name for s in states] == ["look", "carry", "carry", "carry"]
    assert states[2].start_time == 0.0 and states[2].elapsed == pytest.approx(0.2)
    runs = {r.action.name: r for r in tracker.finished}
    assert runs["look"].start == 0.0 and runs["look"].end == pytest.approx(0.1) and runs["look"].status == "SUCCESS"
    assert runs["carry"].end == pytest.approx(0.3)
    assert [r.index_in_trial for r in sorted(tracker.finished, key=lambda r: r.run)] == [0, 1]


def test_an_action_that_finishes_within_one_tick_is_not_lost():
    clock = Clock()
    tracker = BehaviourTreeTracker(toy_task(), clock=clock)
    grasp = ActionScope(Steps("close", 1), "grasp", tracker)  # SUCCESS on its first tick
    idle = Steps("wait", 3)  # not an action of the task: no scope
    root = py_trees.composites.Sequence("seq", memory=True, children=[grasp, idle])
    states = tick_and_track(root, tracker, clock, 3)
    assert states[0].name == "grasp" and states[0].elapsed == 0.0
    assert [r.action.name for r in tracker.runs_since_last_update()] == []
    assert states[1].id is None and states[2].id is None
    (run,) = tracker.finished
    assert run.start == run.end == 0.0 and run.status == "SUCCESS"


def test_one_tick_action_followed_by_another_in_the_same_tick():
    clock = Clock()
    tracker = BehaviourTreeTracker(toy_task(), clock=clock)
    root = py_trees.composites.Sequence("seq", memory=True, children=[
        ActionScope(Steps("close", 1), "grasp", tracker), ActionScope(Steps("drive", 2), "carry", tracker)])
    states = tick_and_track(root, tracker, clock, 2)
    # grasp owns the tick it ran in; carry, opened in the same tick, takes over with its true start time
    assert [s.name for s in states] == ["grasp", "carry"]
    assert states[1].start_time == 0.0 and states[1].elapsed == pytest.approx(0.1) and states[1].index_in_trial == 1
    assert [(e.kind, e.action) for e in tracker.events] == [("start", "grasp"), ("end", "grasp"), ("start", "carry"),
                                                            ("end", "carry")]


def test_one_tick_sibling_re_ticked_in_a_parallel_does_not_hide_the_running_action():
    clock = Clock()
    tracker = BehaviourTreeTracker(toy_task(), clock=clock)
    carry = ActionScope(Steps("drive", 5), "carry", tracker)
    look = ActionScope(Steps("glance", 1), "look", tracker)  # SUCCESS each tick, restarted by the Parallel
    root = py_trees.composites.Parallel("p", policy=ParallelPolicy.SuccessOnSelected([carry], synchronise=False),
                                        children=[carry, look])
    states = tick_and_track(root, tracker, clock, 5)
    assert [s.name for s in states] == ["carry"] * 5
    assert [r.action.name for r in tracker.finished].count("look") == 5


def test_interrupted_scope_is_closed_as_interrupted():
    clock = Clock()
    tracker = BehaviourTreeTracker(toy_task(), clock=clock)
    flag = {"stop": False}

    class Emergency(py_trees.behaviour.Behaviour):
        def update(self) -> Status:
            return Status.SUCCESS if flag["stop"] else Status.FAILURE

    carry = ActionScope(Steps("drive", 100), "carry", tracker)
    root = py_trees.composites.Selector("sel", memory=False, children=[Emergency("emergency"), carry])
    tick_and_track(root, tracker, clock, 2)
    flag["stop"] = True
    clock.t = 0.2
    root.tick_once()
    assert tracker.update(Observation(time=0.2)).id is None
    (run,) = tracker.finished
    assert run.status == "INTERRUPTED" and run.end == pytest.approx(0.2)


def test_unknown_action_name_is_a_clear_error():
    with pytest.raises(TaskModelError, match="no action 'fly'.*approach, grasp"):
        ActionScope(Steps("x", 1), "fly", BehaviourTreeTracker(toy_task(), clock=Clock()))


class World:
    """The robot's state the replayed actions write and the observation source reads."""

    def __init__(self, clock: Clock, drop_at: float | None) -> None:
        self.clock, self.drop_at = clock, drop_at
        self.gripper = -0.5
        self.index = 0

    def observe(self) -> Observation:
        gripper = self.gripper
        if self.drop_at is not None and self.clock.t >= self.drop_at - 1e-9:
            gripper = -0.5
        self.index += 1
        return Observation(time=self.clock.t, index=self.index, gripper=gripper,
                           sensor_times={"gripper": self.clock.t})


class Raising(Detector):
    name = "raising"

    def score_frame(self, context):
        raise RuntimeError("broken plugin")


def build(drop_at: float | None, extra_detectors=(), observe=None):
    task = toy_task()
    clock = Clock()
    world = World(clock, drop_at)
    tracker = BehaviourTreeTracker(task, clock=clock)
    monitor = Monitor(task, [ExpectationDetector(task), *extra_detectors], tracker=tracker)

    def close(_):
        world.gripper = 0.5

    task_seq = py_trees.composites.Sequence("task", memory=True, children=[
        ActionScope(Steps("drive to shelf", 3), "approach", tracker),
        ActionScope(Steps("close gripper", 1, on_tick=close), "grasp", tracker),
        ActionScope(Steps("drive to table", 10), "carry", tracker),
    ])
    guard = MonitorGuard(monitor, observe or world.observe)
    monitored = py_trees.composites.Parallel("monitored task", policy=ParallelPolicy.SuccessOnSelected([task_seq]),
                                             children=[task_seq, guard])
    recovery = Steps("recover", 1)
    root = py_trees.composites.Selector("root", memory=False, children=[monitored, recovery])
    return root, guard, recovery, monitor, clock


def run_tree(root, clock, ticks: int) -> list[Status]:
    statuses = []
    for i in range(ticks):
        clock.t = round(i * 0.1, 6)
        root.tick_once()
        statuses.append(root.status)
        if root.status != Status.RUNNING:
            break
    return statuses


def test_nominal_run_never_enters_recovery():
    root, guard, recovery, monitor, clock = build(drop_at=None)
    statuses = run_tree(root, clock, 30)
    assert statuses[-1] == Status.SUCCESS and recovery.status == Status.INVALID
    report = monitor.finish()
    assert [a.name for a in report.actions] == ["approach", "grasp", "carry"]
    assert all(a.verdict == "nominal" for a in report.actions)


def test_guard_switches_the_tree_to_recovery_with_the_explanation():
    root, guard, recovery, monitor, clock = build(drop_at=0.7)
    statuses = run_tree(root, clock, 30)
    assert statuses[-1] == Status.SUCCESS and recovery.status == Status.SUCCESS
    assert len(statuses) == 8  # the drop at t = 0.7 s is caught on that very tick
    assert guard.status == Status.FAILURE
    assert guard.failure.verdict == "drop" and guard.failure.action.name == "carry"
    assert "pick the object up again" in guard.feedback_message
    assert "gripper = -0.50, expected above 0.25" in guard.feedback_message
    report = monitor.finish()
    carry = next(a for a in report.actions if a.name == "carry")
    assert carry.verdict == "drop" and carry.onset == pytest.approx(0.7)


def test_a_raising_detector_or_observation_source_does_not_break_the_tree():
    root, guard, recovery, monitor, clock = build(drop_at=0.7, extra_detectors=[Raising(toy_task())])
    statuses = run_tree(root, clock, 30)
    assert statuses[-1] == Status.SUCCESS and recovery.status == Status.SUCCESS
    assert "raising" in monitor.degraded

    def broken_source():
        raise OSError("camera unplugged")

    root, guard, recovery, monitor, clock = build(drop_at=None, observe=broken_source)
    statuses = run_tree(root, clock, 30)
    assert statuses[-1] == Status.SUCCESS and recovery.status == Status.INVALID
    assert guard.errors > 0 and "camera unplugged" in guard.feedback_message


def test_example_tree_replays_a_simulated_drop_and_takes_the_recovery_branch():
    pytest.importorskip("taskmon.simulator")
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "bt_recovery.py"
    spec = importlib.util.spec_from_file_location("bt_recovery_example", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    result = example.run("bookshelf_place", "book_dropped", seed=3, verbose=False)
    assert result["recovered"] and result["status"] == Status.SUCCESS
    assert result["failure"].verdict == "book_dropped"
    # the tree stopped the task: the later actions never started, the failing one was interrupted
    assert [r.action.name for r in result["finished"]] == ["approach"]
    assert result["finished"][0].status == "INTERRUPTED"


def _read_blackboard(namespace: str) -> dict:
    from taskmon.tracking.guard import BLACKBOARD_KEYS

    reader = py_trees.blackboard.Client(name="reader", namespace=namespace)
    for key in BLACKBOARD_KEYS:
        reader.register_key(key=key, access=py_trees.common.Access.READ)
    return {key: reader.get(key) for key in BLACKBOARD_KEYS}


def test_guard_writes_the_failure_to_the_blackboard_and_keeps_feedback_short():
    from taskmon.tracking.guard import FEEDBACK_CHARS

    py_trees.blackboard.Blackboard.clear()
    root, guard, recovery, monitor, clock = build(drop_at=None)
    run_tree(root, clock, 3)
    assert _read_blackboard("/taskmon") == {"verdict": "nominal", "failure_mode": None, "action": "grasp",
                                            "onset": None, "evidence": "", "recovery": "", "level": "ok"}
    root, guard, recovery, monitor, clock = build(drop_at=0.7)
    run_tree(root, clock, 30)
    board = _read_blackboard("/taskmon")
    assert board["verdict"] == board["failure_mode"] == "drop" and board["action"] == "carry"
    assert board["onset"] == pytest.approx(0.7) and board["recovery"] == "pick the object up again"
    assert "gripper = -0.50, expected above 0.25" in board["evidence"] and len(board["evidence"]) <= 120
    assert len(guard.feedback_message) <= FEEDBACK_CHARS < len(guard.failure.explanation) + 1
    assert guard.feedback_message.startswith("drop during 'carry' at 0.70 s: expectation 'holding'")


def test_guard_on_a_worker_steps_asynchronously_and_still_catches_the_drop():
    from taskmon.monitor.worker import MonitorWorker

    py_trees.blackboard.Blackboard.clear()
    root, guard, recovery, monitor, clock = build(drop_at=0.7)
    worker = MonitorWorker(monitor.step, maxsize=4)
    guard.monitor, guard.asynchronous = worker, True
    try:
        statuses = []
        for i in range(40):
            clock.t = round(i * 0.1, 6)
            root.tick_once()
            statuses.append(root.status)
            worker.drain(5)  # the tree ticks at 10 Hz; the worker keeps up
            if root.status != Status.RUNNING:
                break
    finally:
        worker.close()
    assert recovery.status == Status.SUCCESS and guard.failure.verdict == "drop"
    assert 8 <= len(statuses) <= 9  # the verdict of the drop tick arrives on that tick or the next
    assert worker.dropped == 0 and _read_blackboard("/taskmon")["verdict"] == "drop"


def test_a_monitoring_error_is_unmonitored_on_the_blackboard_never_nominal():
    py_trees.blackboard.Blackboard.clear()

    def broken_source():
        raise OSError("camera unplugged")

    root, guard, recovery, monitor, clock = build(drop_at=None, observe=broken_source)
    run_tree(root, clock, 3)
    board = _read_blackboard("/taskmon")
    assert board["verdict"] == "unmonitored" and board["level"] == "error"
    assert "camera unplugged" in board["evidence"]
