"""A toy task, toy trials and toy detectors for the monitor, fusion, models-dir and CLI tests.

Frames tick at 10 Hz. The robot reaches (id 0), grasps (1), carries (2) and
places (3); while carrying, the wrench reads the book's weight (fz about
-10 N). A drop makes fz jump to 0 from a given frame on.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from pydantic import ConfigDict

from taskmon.detectors.config import DetectorConfig
from taskmon.detectors.contract import Detector, FrameContext, ProgressCallback, Score
from taskmon.detectors.discovery import InstalledDetector
from taskmon.task.model import TaskModel
from taskmon.trial.trial import GRIPPER, WRENCH, WRENCH_AXES, Labels, Stream, Trial

DT = 0.1
SEGMENTS = ((0, 20), (1, 10), (2, 30), (3, 20))  # (action id, frames): 80 frames, 8 s


def toy_task(**changes: Any) -> TaskModel:
    data: dict[str, Any] = {
        "schema_version": 1,
        "task": "toy_carry",
        "robot": {"name": "toy", "urdf": "bundled:mobile_manipulator"},
        "modalities": ["wrench", "gripper"],
        "actions": [
            {"id": 0, "name": "reach", "duration": {"max": 4.0}},
            {"id": 1, "name": "grasp", "duration": {"max": 2.0}},
            {"id": 2, "name": "carry", "duration": {"max": 6.0}},
            {"id": 3, "name": "place", "duration": {"max": 4.0}},
        ],
        "failure_modes": [
            {"name": "drop", "class_id": 1, "actions": ["carry"], "description": "the book fell from the gripper",
             "recovery": "pick the book up again", "signatures": ["weight"]},
            {"name": "collision", "class_id": 2, "actions": ["carry", "place"],
             "description": "the arm hit the shelf", "signatures": ["bump"]},
        ],
        "detectors": [{"type": "toy_weight", "name": "weight"}],
    }
    data.update(changes)
    return TaskModel.model_validate(data)


def toy_trial(name: str = "t0", seed: int = 0, drop_at: int | None = None, repeat: int = 1,
              nan_frames: Sequence[int] = ()) -> Trial:
    """A toy trial; ``drop_at`` makes it a drop (outcome 1) from that frame on; ``repeat`` loops the task."""
    rng = np.random.default_rng(seed)
    actions = np.concatenate([np.full(n, a) for _ in range(repeat) for a, n in SEGMENTS])
    m = len(actions)
    times = np.arange(m) * DT
    wrench = rng.normal(0.0, 0.2, size=(m, 6))
    wrench[actions == 2, 2] += -10.0
    gripper = np.where(np.isin(actions, [1, 2]), 0.5, -0.5)
    labels = Labels(outcome=0)
    if drop_at is not None:
        wrench[drop_at:, 2] = rng.normal(0.0, 0.2, size=m - drop_at)
        gripper[drop_at:] = 0.0
        end = int(np.flatnonzero(actions == 2)[-1])
        labels = Labels(outcome=1, outcome_name="drop", anomalies=[(drop_at, max(end, drop_at))])
    for i in nan_frames:
        wrench[i] = np.nan
    return Trial(name=name, frame_times=times,
                 streams={WRENCH: Stream(times, wrench, WRENCH_AXES), GRIPPER: Stream(times, gripper[:, None])},
                 actions=actions, labels=labels, task="toy_carry", robot="toy")


class WeightDetector(Detector):
    """|fz - nominal mean of fz in this action| in nominal standard deviations."""

    name: ClassVar[str] = "toy_weight"
    version: ClassVar[str] = "1"
    modalities: ClassVar[tuple[str, ...]] = ("wrench",)
    per_action_thresholds: ClassVar[bool] = False

    def __init__(self, task: TaskModel, config: Mapping[str, Any] | None = None,
                 instance_name: str | None = None) -> None:
        super().__init__(task, config, instance_name)
        n = max(a.id for a in task.actions) + 1
        self.mean = np.zeros(n)
        self.std = np.ones(n)

    def fit(self, trials: Sequence[Trial], progress: ProgressCallback | None = None) -> None:
        values: dict[int, list[float]] = {}
        for i, trial in enumerate(trials):
            fz = trial.per_frame(WRENCH)[:, 2]
            for a, v in zip(trial.actions, fz):
                values.setdefault(int(a), []).append(float(v))
            if progress:
                progress(i + 1, len(trials))
        for a, v in values.items():
            self.mean[a] = float(np.mean(v))
            self.std[a] = max(float(np.std(v)), 1e-3)
        self.fitted = True

    def score_frame(self, context: FrameContext) -> Score | None:
        a = context.action.id
        if a is None or context.observation.wrench is None:
            return None
        value = abs(float(context.observation.wrench[2]) - self.mean[a]) / self.std[a]
        return Score(value, evidence=f"wrench.fz = {context.observation.wrench[2]:.1f} N, "
                                     f"expected {self.mean[a]:.1f} N")

    def state_tensors(self) -> dict[str, np.ndarray]:
        return {"mean": self.mean, "std": self.std}

    def load_state_tensors(self, tensors: Mapping[str, np.ndarray]) -> None:
        self.mean = np.asarray(tensors["mean"])
        self.std = np.asarray(tensors["std"])


class RaisingConfig(DetectorConfig):
    fail_at: int = 5


class RaisingDetector(Detector):
    """Raises from frame ``fail_at`` on."""

    name: ClassVar[str] = "toy_raising"
    modalities: ClassVar[tuple[str, ...]] = ()
    config_model: ClassVar[type[DetectorConfig]] = RaisingConfig

    def __init__(self, task: TaskModel, config: Mapping[str, Any] | None = None,
                 instance_name: str | None = None) -> None:
        super().__init__(task, config, instance_name)
        self.calls = 0

    def score_frame(self, context: FrameContext) -> Score | None:
        self.calls += 1
        if context.index >= int(self.config.get("fail_at", 5)):
            raise ValueError("boom")
        return Score(0.0)


class FakeClock:
    """An injectable timer: detectors advance it to pretend they are slow."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class SlowConfig(DetectorConfig):
    model_config = ConfigDict(arbitrary_types_allowed=True)

    clock: FakeClock | None = None
    ms: float = 100.0
    slow: set[int] | None = None


class SlowDetector(Detector):
    """Takes ``ms`` (on the fake clock) per frame on frames listed in ``slow`` (all when None)."""

    name: ClassVar[str] = "toy_slow"
    config_model: ClassVar[type[DetectorConfig]] = SlowConfig

    def __init__(self, task: TaskModel, config: Mapping[str, Any] | None = None,
                 instance_name: str | None = None) -> None:
        super().__init__(task, config, instance_name)
        self.clock: FakeClock = self.config["clock"]
        self.calls = 0

    def score_frame(self, context: FrameContext) -> Score | None:
        self.calls += 1
        slow = self.config.get("slow")
        if slow is None or context.index in slow:
            self.clock.now += float(self.config.get("ms", 100.0)) / 1000.0
        return Score(0.0)


class ConstantConfig(DetectorConfig):
    value: float = 0.0
    mode: str | None = None
    at_end: list[str] | None = None


class ConstantDetector(Detector):
    """Always the same raw score (an end-of-action verdict optional)."""

    name: ClassVar[str] = "toy_constant"
    config_model: ClassVar[type[DetectorConfig]] = ConstantConfig

    def score_frame(self, context: FrameContext) -> Score | None:
        return Score(float(self.config.get("value", 0.0)), failure_mode=self.config.get("mode"))

    def action_ended(self, action, context):  # type: ignore[no-untyped-def]
        at_end = self.config.get("at_end")
        if at_end and action.name in at_end:
            return Score(5.0, evidence="clip looks wrong", failure_mode=self.config.get("mode"))
        return None


def installed(*classes: type[Detector]) -> list[InstalledDetector]:
    """Entries for monkeypatching ``installed_detectors`` so that toy classes look installed."""
    return [InstalledDetector(c.name, f"tests:{c.__name__}", "taskmon-tests", "0", c) for c in classes]


def fitted_weight(task: TaskModel) -> WeightDetector:
    """The toy weight detector fitted and calibrated on 8 nominal toy trials."""
    detector = WeightDetector(task, instance_name="weight")
    nominal = [toy_trial(f"n{i}", seed=i) for i in range(8)]
    detector.fit(nominal)
    detector.calibrate(nominal, target_fpr=0.0)
    return detector


def fit_toy_on_cli(trials: Sequence[Trial], work: Any, *options: str) -> int:
    """``taskmon fit`` of the toy task on these trials, saved under ``work`` (trials/, task.yaml, models m/)."""
    import json

    from taskmon.cli import main
    from taskmon.trial.native import write_trial

    folder = work / "trials"
    for trial in trials:
        write_trial(trial, folder / trial.name)
    task_file = work / "task.yaml"
    task_file.write_text(json.dumps(toy_task().model_dump(mode="json", exclude_none=True)))
    return main(["fit", "--task", str(task_file), "--trials", str(folder), "--out", str(work / "m"), "--quiet",
                 *options])
