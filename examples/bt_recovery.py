"""A behaviour tree with taskmon inside: replay a simulated trial, detect the failure, branch to recovery.

    python examples/bt_recovery.py                      # bookshelf_place, the book is dropped
    python examples/bt_recovery.py --failure none       # a nominal run: the tree just succeeds
    python examples/bt_recovery.py --out /tmp/bt_report # also write report.json and report.html

The robot's actions are replayed from a simulated trial: each action
behaviour runs while the recording says the robot executes it. Every action
is wrapped in an ``ActionScope`` so the monitor knows, from the tree, which
action runs; a ``MonitorGuard`` beside the task steps the monitor each tick
and fails as soon as the monitor reports a failure in the current action.
The root selector then takes the recovery branch, which prints the
monitor's explanation and the task's recovery hint.

    root (Selector)
    ├── monitored task (Parallel: succeeds when the task does)
    │   ├── task (Sequence)  [approach] -> [place] -> [release] -> [retract]
    │   └── monitor guard    RUNNING while nominal, FAILURE on a failure
    └── recover              what a real robot would do: the task's recovery hint
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import py_trees
from py_trees.common import ParallelPolicy, Status

from taskmon.detectors.discovery import build_detectors
from taskmon.monitor.monitor import Monitor
from taskmon.observation import Observation, observations_from_trial
from taskmon.task import load_task
from taskmon.task.model import TaskModel
from taskmon.tracking.behaviour_tree import ActionScope, BehaviourTreeTracker
from taskmon.tracking.guard import MonitorGuard
from taskmon.trial.trial import Trial


class ReplayedRobot:
    """The robot, replayed from a recording: one frame per tick, the recorded clock, the recorded senses."""

    def __init__(self, trial: Trial) -> None:
        self.trial = trial
        # the tree tells the monitor which action runs: hide the recorded timeline from the observations
        self.observations = [_without_action(o) for o in observations_from_trial(trial, with_frames=False)]
        self.frame = -1

    def advance(self) -> bool:
        """Move to the next frame; False when the recording is over."""
        if self.frame + 1 >= len(self.observations):
            return False
        self.frame += 1
        return True

    @property
    def at_last_frame(self) -> bool:
        return self.frame == len(self.observations) - 1

    def clock(self) -> float:
        return float(self.trial.frame_times[max(self.frame, 0)])

    def recorded_action(self) -> int | None:
        return None if self.trial.actions is None else int(self.trial.actions[max(self.frame, 0)])

    def observe(self) -> Observation:
        return self.observations[self.frame]


def _without_action(observation: Observation) -> Observation:
    observation.action_id = None
    return observation


class ReplayedAction(py_trees.behaviour.Behaviour):
    """Executes one action by replaying it: RUNNING while the recording is in it, SUCCESS once it moved on."""

    def __init__(self, name: str, action_id: int, robot: ReplayedRobot) -> None:
        super().__init__(name)
        self.action_id = action_id
        self.robot = robot
        self.seen = False

    def initialise(self) -> None:
        self.seen = False

    def update(self) -> Status:
        if self.robot.recorded_action() == self.action_id:
            self.seen = True
            return Status.SUCCESS if self.robot.at_last_frame else Status.RUNNING
        if not self.seen and self.robot.recorded_action() is not None and self.robot.frame == 0:
            return Status.FAILURE  # the recording does not start with this action
        return Status.SUCCESS


class Recover(py_trees.behaviour.Behaviour):
    """The recovery branch: a real robot would run a recovery skill; here it reports what it would do."""

    def __init__(self, guard: MonitorGuard, task: TaskModel) -> None:
        super().__init__("recover")
        self.guard = guard
        self.task = task
        self.message = ""

    def update(self) -> Status:
        verdict = self.guard.failure
        if verdict is None:
            self.feedback_message = "nothing to recover from"
            return Status.FAILURE
        mode = self.task.failure_mode_by_name(verdict.verdict)
        hint = mode.recovery if mode is not None and mode.recovery else "stop and ask an operator"
        self.message = (f"RECOVERY at t={verdict.time:.2f} s: {verdict.verdict} during "
                        f"'{verdict.action.name}'.\n  why: {self.guard.feedback_message}\n  doing: {hint}")
        self.feedback_message = hint
        return Status.SUCCESS


def build_tree(task: TaskModel, robot: ReplayedRobot, monitor: Monitor,
               tracker: BehaviourTreeTracker) -> tuple[py_trees.behaviour.Behaviour, MonitorGuard, Recover]:
    steps = [ActionScope(ReplayedAction(a.name, a.id, robot), a.name, tracker) for a in task.actions]
    sequence = py_trees.composites.Sequence("task", memory=True, children=steps)
    guard = MonitorGuard(monitor, robot.observe)  # after the task: scopes record their events first
    monitored = py_trees.composites.Parallel("monitored task", policy=ParallelPolicy.SuccessOnSelected([sequence]),
                                             children=[sequence, guard])
    recover = Recover(guard, task)
    root = py_trees.composites.Selector("root", memory=False, children=[monitored, recover])
    return root, guard, recover


def run(task_name: str = "bookshelf_place", failure: str | None = "book_dropped", seed: int = 3,
        out: Path | None = None, verbose: bool = True) -> dict:
    from taskmon.simulator import simulate_trial

    task = load_task(task_name)
    trial = simulate_trial(task, rng=seed, failure=failure, keep_frames=out is not None,
                           name=f"bt_{failure or 'nominal'}_{seed}")
    robot = ReplayedRobot(trial)
    tracker = BehaviourTreeTracker(task, clock=robot.clock)
    detectors = build_detectors(task, only=["expectations"])  # needs no training
    monitor = Monitor(task, detectors, tracker=tracker, trial_name=trial.name)
    root, guard, recover = build_tree(task, robot, monitor, tracker)
    tree = py_trees.trees.BehaviourTree(root)
    ticks = 0
    while robot.advance():
        tree.tick()
        ticks += 1
        if root.status != Status.RUNNING:
            break
    report = monitor.finish()
    took_recovery = recover.status == Status.SUCCESS
    if verbose:
        print(f"{trial.name}: {ticks} ticks, tree {root.status.name}, "
              f"{'recovery branch taken' if took_recovery else 'no recovery needed'}")
        if took_recovery:
            print(recover.message)
        print("actions the monitor saw through the tree:",
              ", ".join(f"{a.name} [{a.verdict}]" for a in report.actions))
    if out is not None:
        from taskmon.report.html import write_html

        out.mkdir(parents=True, exist_ok=True)
        (out / "report.json").write_text(report.model_dump_json(indent=1))
        print("report:", write_html(report, trial, out))
    return {"ticks": ticks, "status": root.status, "recovered": took_recovery, "report": report,
            "failure": guard.failure, "finished": list(tracker.finished)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="bookshelf_place")
    parser.add_argument("--failure", default="book_dropped", help="a failure mode of the task, or 'none'")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--out", type=Path, default=None, help="folder for report.json and report.html")
    args = parser.parse_args(argv)
    failure = None if args.failure in ("none", "nominal") else args.failure
    run(args.task, failure, args.seed, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
