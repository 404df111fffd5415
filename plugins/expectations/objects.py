"""Expectations about objects: predicates over the object boxes, checked frame by frame.

A task YAML states them next to its signal expectations, e.g.::

    - {name: item_in_destination, object: item, predicate: inside, of: destination_container, when: at_end}
    - {name: item_in_gripper, object: item, predicate: near, to: end_effector}

Each predicate turns one frame's boxes into one number and compares it with
its threshold (see :class:`taskmon.task.model.ObjectExpectation`):

- ``visible``: the fraction of the object's box inside the image (0 when it has no box);
- ``inside``: the fraction of its box inside the box of ``of`` (an object, or a fixed-box region);
- ``near``: the gap in pixels between its box and the box of ``to`` (0 when they overlap);
- ``moved`` / ``still``: how far its box centre moved since the action started (since ``after_s``),
  minus the motion of ``relative_to``'s centre when given;
- ``keeps_size``: the largest relative change of its box's width or height since then (0.4: one of them
  grew or shrank by 40 %), each divided by the same change of ``relative_to``'s box when given (a camera
  that comes closer scales both boxes alike).

Pixels are those of the task camera's image width (``robot.camera.width``), so
a trial recorded at another size reads the same. ``when: always / eventually /
at_end``, ``within_s`` and ``after_s`` work as for signal expectations (see
:mod:`taskmon_plugins.expectations.rules`), and a violation is a
:class:`~taskmon_plugins.expectations.rules.Violation` with the same fields
and a sentence. A frame without a box for an object (occlusion, a detector
that missed it) is no opinion, never a violation; only ``visible`` reads a
missing box as its answer, and only when the trial has boxes for that object
at all.

The end effector's box is read from the trial when it has one; otherwise it
is projected from the URDF, the joint positions and the camera pose (the
recorded pose, or forward kinematics to ``robot.camera.frame``) with
:func:`taskmon.robot.projection.frame_box`, so ``near(obj, end_effector)``
works on any robot with a URDF.

For the report's evidence plots, :attr:`ObjectChecker.readings` holds each
frame's predicate values against their thresholds in the trace format of
:mod:`taskmon.report.traces` (the detector puts them in
``ScoreDetails.extras["traces"]`` next to the signal readings), with the
boxes each predicate read under ``objects`` so that the key frames can draw
them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from taskmon_plugins.expectations.rules import RunEnds, Violation

from taskmon.errors import TaskmonError
from taskmon.observation import ActionState, Observation
from taskmon.robot.camera import intrinsics_matrix
from taskmon.robot.model import RobotModel
from taskmon.robot.projection import frame_box, hand_geometries
from taskmon.task.model import END_EFFECTOR, Action, BoxROI, ObjectExpectation, TaskModel
from taskmon.trial.boxes import box_gap, centre, fraction_inside

_EPS = 1e-9


@lru_cache(maxsize=8)
def _robot(urdf: str, task_dir: str | None) -> RobotModel:
    return RobotModel.load(urdf, task_dir)


class EndEffectorProjection:
    """The end effector's image box from forward kinematics, for trials that record none.

    Needs ``robot.urdf``, ``robot.end_effector_frame`` and ``robot.camera``; without them (or a
    URDF that cannot be loaded) :meth:`box` is None and ``near(obj, end_effector)`` has no opinion.
    """

    def __init__(self, task: TaskModel) -> None:
        self.task = task
        self._ready: bool | None = None
        self.reason = ""

    def _load(self) -> bool:
        if self._ready is not None:
            return self._ready
        robot = self.task.robot
        self._ready = False
        if robot.end_effector_frame is None or robot.camera is None:
            self.reason = "the task's robot names no end_effector_frame or camera"
            return False
        source = getattr(self.task, "_source_path", None)
        try:
            self.model = _robot(robot.urdf, str(Path(source).parent) if source else None)
            self.geometries = hand_geometries(self.model, robot.end_effector_frame)
            self.model.frame_id(robot.camera.frame)
        except TaskmonError as exc:
            self.reason = str(exc)
            return False
        self._K: dict[tuple[int, int], np.ndarray] = {}
        self._ready = True
        return True

    def box(self, observation: Observation, size: tuple[int, int]) -> np.ndarray | None:
        """[x0, y0, x1, y1] in an image of ``size`` (width, height), or None (no joints, out of view)."""
        if observation.joint_positions is None or not self._load():
            return None
        names = observation.joint_names or self.model.joint_names
        if len(names) != len(observation.joint_positions):
            return None
        robot = self.task.robot
        assert robot.camera is not None and robot.end_effector_frame is not None
        q = self.model.configuration(np.asarray(observation.joint_positions, dtype=np.float64), names)
        if observation.camera_pose is not None:
            camera = np.asarray(observation.camera_pose, dtype=np.float64)
        else:
            camera = self.model.camera_pose(q, robot.camera.frame, robot.base_frame)
        if size not in self._K:
            self._K[size] = intrinsics_matrix(self.task, *size)
        return frame_box(self.model, q, camera, self._K[size], size[0], size[1], robot.end_effector_frame,
                         self.geometries, robot.base_frame)


def _finite(box: np.ndarray | None) -> np.ndarray | None:
    if box is None:
        return None
    box = np.asarray(box, dtype=np.float64).reshape(-1)
    return box if len(box) == 4 and np.all(np.isfinite(box)) else None


@dataclass
class _Run:
    """The running action, as the object checks remember it."""

    action: Action
    start_time: float
    last_time: float
    reference: dict[str, np.ndarray] = field(default_factory=dict)  # moved / still / keeps_size: at the start
    satisfied: dict[str, bool] = field(default_factory=dict)
    best: dict[str, float] = field(default_factory=dict)
    best_value: dict[str, float] = field(default_factory=dict)
    last_value: dict[str, float] = field(default_factory=dict)
    missed: dict[str, Violation] = field(default_factory=dict)
    finished: bool = False


class ObjectChecker(RunEnds):
    """Streams observations through a task's object expectations (see the module docstring).

    It follows the running action the way :class:`~taskmon_plugins.expectations.rules.ExpectationChecker`
    does, so the detector calls both with the same frames and action ends.
    """

    def __init__(self, task: TaskModel) -> None:
        self.task = task
        self.rules: dict[int, list[ObjectExpectation]] = {
            a.id: a.object_expectations for a in task.actions if a.object_expectations}
        self.regions: dict[int, dict[str, np.ndarray]] = {
            a.id: {r.name: np.asarray(r.box, dtype=np.float64) for r in a.rois if isinstance(r, BoxROI)}
            for a in task.actions}
        self.objects = set(task.known_objects())  # a name that is an object is never read as a region
        camera = task.robot.camera
        self.width = camera.width if camera is not None else None
        self.height = camera.height if camera is not None else None
        self.end_effector = EndEffectorProjection(task)
        self.reset()

    @property
    def active(self) -> bool:
        return bool(self.rules)

    def reset(self) -> None:
        self._run: _Run | None = None
        self._trial_start: float | None = None
        self._ended: list[tuple[_Run, float]] = []
        self._last_time: float | None = None
        self._frame_period = 0.0
        self.readings: list[dict[str, Any]] = []  # this frame's predicate values against their thresholds
        #: the object expectations of the run _finish last ended that never had boxes to read (no opinion)
        self.unchecked: list[str] = []

    # -- per frame ----------------------------------------------------------------------------
    def frame(self, observation: Observation, action: ActionState,
              trial_start: float | None = None) -> list[Violation]:
        self.readings = []
        if not self.rules:
            return []
        if self._trial_start is None:
            self._trial_start = observation.time if trial_start is None else trial_start
        if self._last_time is not None and observation.time > self._last_time:
            self._frame_period = observation.time - self._last_time
        self._last_time = observation.time
        run = self._follow(observation, action)
        if run is None:
            return []
        run.last_time = observation.time
        rules = self.rules.get(run.action.id, [])
        if not rules:
            return []
        elapsed = observation.time - run.start_time
        boxes = _FrameBoxes(self, observation, run.action.id)
        found: list[Violation] = []
        for rule in rules:
            found.extend(self._check(rule, run, boxes, observation.time, elapsed))
        return found

    def _follow(self, observation: Observation, action: ActionState) -> _Run | None:
        current = self.task.action_by_id(action.id) if action.id is not None else None
        run = self._run
        if run is not None and current is not None and run.action.id == current.id \
                and abs(run.start_time - action.start_time) < 1e-9:
            return run
        if run is not None and not run.finished:
            self._ended.append((run, observation.time))
            del self._ended[:-4]
        self._run = None if current is None else _Run(current, action.start_time, observation.time)
        return self._run

    def _check(self, e: ObjectExpectation, run: _Run, boxes: _FrameBoxes, time: float,
               elapsed: float) -> list[Violation]:
        if elapsed + _EPS < e.after_s:
            return []
        value = boxes.value(e, run)
        finite = math.isfinite(value)
        if finite:
            run.last_value[e.name] = value
            self.readings.append(self._reading(e, value, boxes))
        if e.when == "always":
            margin = self._margin(e, value) if finite else 0.0
            if margin >= 0:
                return []
            return [self._violation(e, "always", run.action, time, margin, value, self._state(e, value))]
        if e.when == "eventually":
            assert e.within_s is not None
            if run.satisfied.get(e.name):
                return []
            if elapsed <= e.within_s + _EPS:
                if finite:
                    margin = self._margin(e, value)
                    if margin >= 0:
                        run.satisfied[e.name] = True
                    elif margin > run.best.get(e.name, -math.inf):
                        run.best[e.name], run.best_value[e.name] = margin, value
                return []
            if e.name not in run.best:
                return []  # no box before the deadline: no opinion
            if e.name not in run.missed:
                run.missed[e.name] = self._missed(e, run, time)
            return [run.missed[e.name]]
        return []  # at_end: when the action ends

    # -- action end: RunEnds.action_ended / trial_ended call _finish -----------------------
    def _finish(self, run: _Run, end: float) -> list[Violation]:
        run.finished = True
        # checks without a single box to read in the run had no opinion: they neither held nor failed
        self.unchecked = [e.name for e in self.rules.get(run.action.id, []) if e.name not in run.last_value]
        found: list[Violation] = []
        for e in self.rules.get(run.action.id, []):
            if e.when == "eventually" and not run.satisfied.get(e.name) and e.name not in run.missed \
                    and e.name in run.best:
                found.append(self._missed(e, run, end))
            elif e.when == "at_end" and e.name in run.last_value:
                value = run.last_value[e.name]
                margin = self._margin(e, value)
                if margin < 0:
                    found.append(self._violation(e, "at_end", run.action, run.last_time, margin, value,
                                                 f"{self._state(e, value)} at the end of the action"))
        return found

    # -- report traces --------------------------------------------------------------------------
    @staticmethod
    def _label(e: ObjectExpectation) -> str:
        """What the predicate's number measures, short enough for a plot's axis."""
        if e.predicate == "visible":
            return f"{e.object} in view"
        if e.predicate == "inside":
            return f"{e.object} inside {e.target}"
        if e.predicate == "near":
            return f"{e.object} gap to {e.target or END_EFFECTOR}"
        relative = f" vs {e.relative_to}" if e.relative_to else ""
        if e.predicate == "keeps_size":
            return f"{e.object} size change{relative}"
        return f"{e.object} displacement{relative}"

    def _reading(self, e: ObjectExpectation, value: float, boxes: _FrameBoxes) -> dict[str, Any]:
        """One trace sample in the format of :mod:`taskmon.report.traces`: the predicate's number against
        its threshold, and under ``objects`` the boxes it read on this frame (the object, and the container,
        region or object it is compared with), in the pixels of the trial's own images: ``size`` when the frame
        was read, else left out (the report then takes the size of the frames it draws on)."""
        unit = "fraction" if e.predicate in ("visible", "inside", "keeps_size") else "px"
        item: dict[str, Any] = {"name": e.name, "label": self._label(e), "value": float(value), "unit": unit,
                                "above": e.threshold if e.at_least else None,
                                "below": None if e.at_least else e.threshold, "when": e.when}
        named = {e.object: boxes.box(e.object)}
        if e.predicate == "inside" and e.target:
            named[e.target] = boxes.region(e.target)
        elif e.predicate == "near":
            named[e.target or END_EFFECTOR] = boxes.box(e.target or END_EFFECTOR)
        elif e.relative_to:
            named[e.relative_to] = boxes.box(e.relative_to)
        found = {name: [round(float(v), 1) for v in box] for name, box in named.items() if box is not None}
        if found:
            item["objects"] = found
            if boxes.observation.frame is not None:
                item["size"] = [int(boxes.size[0]), int(boxes.size[1])]
        return item

    # -- words ----------------------------------------------------------------------------------
    @staticmethod
    def _margin(e: ObjectExpectation, value: float) -> float:
        return value - e.threshold if e.at_least else e.threshold - value

    @staticmethod
    def _amount(e: ObjectExpectation, value: float) -> str:
        return f"{100 * value:.0f} %" if e.predicate in ("visible", "inside", "keeps_size") else f"{value:.1f} px"

    def _state(self, e: ObjectExpectation, value: float) -> str:
        """What the object's box shows, in an operator's words."""
        obj, amount = f"object '{e.object}'", self._amount(e, value)
        if e.predicate == "visible":
            return f"{obj} is not in view (no box)" if value <= 0 else f"{obj} is {amount} in view"
        if e.predicate == "inside":
            return f"{obj} is {amount} inside '{e.target}'"
        if e.predicate == "near":
            return f"{obj} is {amount} from '{e.target}'"
        relative = f" relative to '{e.relative_to}'" if e.relative_to else ""
        if e.predicate == "keeps_size":
            return f"the box of {obj} changed size by {amount}{relative} since the start of the action"
        return f"{obj} moved {amount}{relative} since the start of the action"

    def _expected(self, e: ObjectExpectation) -> str:
        words = "at least" if e.at_least else "at most"
        return f"expected {words} {self._amount(e, e.threshold)}"

    def _signed(self, e: ObjectExpectation, margin: float) -> str:
        text = self._amount(e, margin)
        return text if margin < 0 else f"+{text}"

    def _missed(self, e: ObjectExpectation, run: _Run, time: float) -> Violation:
        margin = run.best.get(e.name, -math.inf)
        value = run.best_value.get(e.name)
        closest = "no box" if value is None else f"closest {self._amount(e, value)}"
        what = {"visible": "in view", "inside": f"inside '{e.target}'", "near": f"near '{e.target}'",
                "moved": "moved", "still": "still", "keeps_size": "of its starting size"}[e.predicate]
        sentence = (f"object '{e.object}' was never {what} within {e.within_s:.2f} s of the start of the action "
                    f"({self._expected(e)}, {closest})")
        return self._violation(e, "eventually", run.action, time, margin if math.isfinite(margin) else -1.0,
                               value, sentence, with_expected=False)

    def _violation(self, e: ObjectExpectation, kind: str, action: Action, time: float, margin: float,
                   value: float | None, what: str, with_expected: bool = True) -> Violation:
        trial_time = time - (self._trial_start or 0.0)
        unit = "fraction" if e.predicate in ("visible", "inside", "keeps_size") else "px"
        if with_expected:
            what = f"{what}, {self._expected(e)} (margin {self._signed(e, margin)})"
        sentence = f"expectation '{e.name}': {what} at t={trial_time:.2f} s in action '{action.name}'"
        return Violation(name=e.name, kind=kind, action=action.name, time=time, trial_time=trial_time,
                         margin=float(margin), value=None if value is None or not math.isfinite(value)
                         else float(value), bound=e.threshold, unit=unit, sentence=sentence)


class _FrameBoxes:
    """One frame's boxes in the image, the end effector's projected when the trial has none."""

    def __init__(self, checker: ObjectChecker, observation: Observation, action_id: int) -> None:
        self.checker = checker
        self.observation = observation
        self.regions = checker.regions.get(action_id, {})
        frame = observation.frame
        if frame is not None:
            self.size = (int(frame.shape[1]), int(frame.shape[0]))
        else:
            self.size = (checker.width or 0, checker.height or 0)
        # pixels of the task camera's image per pixel of this image
        self.scale = (checker.width / self.size[0]) if checker.width and self.size[0] else 1.0
        self._cache: dict[str, np.ndarray | None] = {}

    def has(self, name: str) -> bool:
        """The trial has boxes for this object (on some frames), or it is the end effector."""
        return name in self.observation.object_boxes or name == END_EFFECTOR

    def box(self, name: str) -> np.ndarray | None:
        if name not in self._cache:
            found = _finite(self.observation.object_boxes.get(name))
            if found is None and name == END_EFFECTOR and self.size[0] > 0:
                found = _finite(self.checker.end_effector.box(self.observation, self.size))
            self._cache[name] = found
        return self._cache[name]

    def region(self, name: str) -> np.ndarray | None:
        """An object's box, else a fixed-box region of the action (in this image's pixels)."""
        if name in self.regions and name not in self.checker.objects:
            return self.regions[name] / self.scale
        return self.box(name)

    def value(self, e: ObjectExpectation, run: _Run) -> float:
        """The predicate's number at this frame; NaN for no opinion."""
        box = self.box(e.object)
        if e.predicate == "visible":
            if box is None:
                return 0.0 if self.has(e.object) else math.nan
            width, height = self.size
            return fraction_inside(box, np.array([0.0, 0.0, width - 1.0, height - 1.0])) if width else 1.0
        if box is None:
            return math.nan
        if e.predicate == "inside":
            outer = self.region(e.target or "")
            return math.nan if outer is None else fraction_inside(box, outer)
        if e.predicate == "near":
            other = self.box(e.target or END_EFFECTOR)
            return math.nan if other is None else box_gap(box, other) * self.scale
        if e.predicate == "keeps_size":
            return self._size_change(e, run, box)
        point = centre(box)
        if e.relative_to is not None:
            other = self.box(e.relative_to)
            if other is None:
                return math.nan
            point = point - centre(other)
        reference = run.reference.setdefault(e.name, point)
        return float(np.linalg.norm(point - reference)) * self.scale

    def _size_change(self, e: ObjectExpectation, run: _Run, box: np.ndarray) -> float:
        """keeps_size: max over width and height of |size / size at the start - 1|, against ``relative_to``."""
        size = _size(box)
        if e.relative_to is not None:
            other = self.box(e.relative_to)
            if other is None:
                return math.nan
            size = size / _size(other)
        if not np.all(np.isfinite(size)) or np.any(size <= _EPS):
            return math.nan
        reference = run.reference.setdefault(e.name, size)
        return float(np.max(np.abs(size / reference - 1.0)))


def _size(box: np.ndarray) -> np.ndarray:
    """(width, height) of a box, at least a pixel each (a box that collapses to a line stays comparable)."""
    return np.maximum(np.array([box[2] - box[0], box[3] - box[1]], dtype=np.float64), 1.0)
