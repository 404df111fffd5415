"""Draft a task YAML from recorded nominal trials: what ``taskmon init`` writes.

A roboticist bringing a new robot has nominal recordings and a URDF; this
module measures from the recordings what a task YAML states, so that the
draft validates, fits and evaluates as written, and every number in it says
where it came from:

- **actions** in the order they ran (ids from ``robot_actions.npy``; names
  from an ``actions.json`` beside the trial or at the dataset root, else from
  the bundled task named in ``task_info.json``, else ``action_<id>``), the
  action graph of the transitions seen, duration bounds at the nominal
  extremes plus a margin (:data:`DURATION_MARGIN`);
- per action, **signal expectations** the nominal data supports: the gripper
  state when every trial holds it through the action (``always``) or reaches
  it (``eventually``); tared force / torque levels on the axis that best
  separates the action from another one (the bound half-way between the
  action's nominal extreme and the other action's); every bound sits outside
  every nominal reading;
- the **robot** block: the URDF (``--urdf``, else ``robot.urdf`` at the
  dataset root, else the bundled robot named in ``task_info.json``), its root
  link as base frame, an end-effector frame by name, the camera from
  ``camera_info.json``;
- **object ROIs** from the objects ``object_boxes.json`` boxes during each
  action, **camera motion** static / moving per action from the camera poses
  (``camera_matrix.npy``, else the URDF's kinematics), scene motion left to
  the ``motion_expectation`` detector, which learns it;
- **object expectations** from the same boxes (:func:`_object_expectations`):
  ``visible`` (boxed and in view in every nominal frame), ``inside``, ``near``
  and ``still``, each where every nominal run supports it, with a margin;
- **failure modes** from labelled failed trials of the ``train`` / ``val``
  splits when there are any (:func:`_failure_modes`), else stubs as comments
  for the user to fill in.

Trials: a dataset folder (its ``train`` split when ``split.json`` exists;
failed trials left out of what is measured), or with a bag ``mapping`` every ROS bag in the
folder (:func:`taskmon.trial.bags.import_bag`).
"""

from __future__ import annotations

import json
import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from taskmon.errors import TaskmonError, TrialError
from taskmon.robot.model import BUNDLED_DIR, RobotModel
from taskmon.task.loading import load_task, parse_task
from taskmon.task.model import END_EFFECTOR, TaskModel
from taskmon.tracking.durations import action_lengths
from taskmon.trial.boxes import box_gap, centre, fraction_inside
from taskmon.trial.checks import has_modality
from taskmon.trial.layouts import find_trials, load_trial, read_split
from taskmon.trial.trial import WRENCH, WRENCH_AXES, Trial

#: Duration bounds: the nominal extremes widened by this fraction (min shrunk, max grown).
DURATION_MARGIN = 0.25
#: Gripper held "through" an action when every trial settles on the state within this fraction of the action.
HOLD_FRACTION = 0.2
#: A force (N) or torque (N m) gap between two actions' nominal ranges smaller than this separates nothing.
MIN_FORCE_GAP = 1.0
MIN_TORQUE_GAP = 0.1
#: Every force axis not bounded otherwise gets a two-sided band at its nominal extremes plus max(STEADY_MARGIN,
#: half the nominal range): an unexpected push or contact. Named "steady" when the range is at most STEADY_WIDTH
#: (N), "band" when wider (an axis the action swings, such as the sideways force while carrying).
STEADY_WIDTH = 3.0
STEADY_MARGIN = 1.0
#: Camera motion within an action below these counts as static (m, degrees).
STATIC_TRANSLATION_M = 0.002
STATIC_ROTATION_DEG = 0.2
#: Object ROI margin as a fraction of the image width.
ROI_MARGIN_FRACTION = 0.04
#: Frames an alarm must last before the fused verdict (``fusion.min_duration_s``).
PERSISTENCE_FRAMES = 4.5
#: The draft's trial-level calibration target (``fusion.target_trial_fpr``): the share of nominal trials a learned
#: detector may alarm on, the deployment requirement a roboticist states per trial, not per frame.
TARGET_TRIAL_FPR = 0.05
#: Nominal trials the motion expectation detector wants (docs/motion.md).
MOTION_TRIALS = 12
#: An object counts as seen in an action when boxed in this fraction of its frames, in every trial.
SEEN_FRACTION = 0.5
#: Object expectations: ``inside`` when at least this share of the object's box lies in the other's box in every
#: nominal frame (the bound: the nominal minimum minus INSIDE_MARGIN, not below INSIDE_FLOOR); ``near`` when the
#: boxes are at most NEAR_FRACTION of the image width apart (the bound: the nominal maximum plus BOX_MARGIN of the
#: width); ``still`` when the box centre moves at most STILL_FRACTION of the width (the bound: the same margin).
INSIDE_MIN = 0.9
INSIDE_MARGIN = 0.2
INSIDE_FLOOR = 0.5
NEAR_FRACTION = 0.02
STILL_FRACTION = 0.01
BOX_MARGIN = 0.02
#: A drafted failure mode's signatures: the expectations violated in at least this share of its labelled trials.
MODE_SIGNATURE_SHARE = 0.5
#: Without labelled failures, a draft's one catch-all failure mode (assumed to last, see _unlisted_failure) ...
UNLISTED_FAILURE = "unlisted_failure"
#: ... and its outcome id, one no label is expected to use (the simulator's and the bundled tasks' are small).
UNLISTED_CLASS_ID = 99

_GRIPPER_STATES = {-0.5: ("open", None, -0.25), 0.0: ("partly_closed", -0.25, 0.25), 0.5: ("closed", 0.25, None)}
_EE_NAMES = ("end_effector", "ee_link", "tool0", "tcp", "gripper_link", "hand", "panda_hand", "ee", "wrist_3_link")
_NAME = re.compile(r"[^A-Za-z0-9_\-]+")


@dataclass
class Draft:
    """A drafted task YAML and what was decided on the way."""

    text: str
    task: TaskModel
    trials: int
    notes: list[str] = field(default_factory=list)


def _name(text: str, fallback: str) -> str:
    cleaned = _NAME.sub("_", str(text)).strip("_-")
    if not cleaned or not cleaned[0].isalpha():
        cleaned = f"{fallback}_{cleaned}" if cleaned else fallback
    return cleaned


def _floor(x: float, digits: int = 2) -> float:
    return math.floor(x * 10 ** digits) / 10 ** digits


def _ceil(x: float, digits: int = 2) -> float:
    return math.ceil(x * 10 ** digits) / 10 ** digits


def _num(x: float) -> str:
    text = f"{x:.2f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


# -- reading the trials -------------------------------------------------------------------------------------
def read_nominal_trials(folder: str | Path, mapping: str | Path | None = None) -> tuple[list[Trial], list[str]]:
    """The nominal trials to draft from, and notes on what was left out."""
    folder = Path(folder)
    notes: list[str] = []
    if mapping is not None:
        from taskmon.trial.bags import import_bag, load_mapping

        spec = load_mapping(mapping)
        if not folder.is_dir():
            raise TrialError(f"{folder}: no such folder of bags")
        bags = sorted(p for p in folder.iterdir()
                      if p.suffix in (".bag", ".mcap", ".db3") or (p.is_dir() and (p / "metadata.yaml").exists()))
        if not bags:
            raise TrialError(f"{folder}: no ROS bag in it (.bag files, or ROS 2 bag folders with metadata.yaml)")
        trials = []
        for bag in bags:
            trial = import_bag(bag, spec).trial
            trial.name = bag.stem
            trial.path = bag
            trials.append(trial)
        notes.append(f"{len(trials)} bags read through {mapping}; a bag has no outcome, each is taken as nominal")
        return trials, notes
    split = "train" if read_split(folder) is not None else None
    trials = [load_trial(p) for p in find_trials(folder, split)]
    if split:
        notes.append(f"the 'train' split of {folder / 'split.json'}: {len(trials)} trials")
    failed = [t.name for t in trials if t.labels.is_nominal is False]
    if failed:
        notes.append(f"{len(failed)} failed trials left out (e.g. {failed[0]})")
    trials = [t for t in trials if t.labels.is_nominal is not False]
    if not trials:
        raise TrialError(f"{folder}: no nominal trial to draft a task from")
    return trials, notes


def read_failed_trials(folder: str | Path) -> list[Trial]:
    """The labelled failed trials ``init`` may draft failure modes from: those of a dataset folder's ``train``
    and ``val`` splits (never ``test``: what a draft is evaluated on), all of them without a split; none for
    bags, which carry no outcome."""
    folder = Path(folder)
    split = read_split(folder)
    paths = find_trials(folder) if split is None else [p for name in ("train", "val") if name in split
                                                        for p in find_trials(folder, name)]
    failed = []
    for path in paths:
        trial = load_trial(path)
        if trial.labels.is_nominal is False and trial.labels.outcome:
            failed.append(trial)
    return failed


def _json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, json.JSONDecodeError) as exc:
        raise TrialError(f"{path}: not readable JSON ({exc})") from None


def _trial_info(trial: Trial) -> dict[str, Any]:
    if trial.path is not None and trial.path.is_dir():
        info = _json(trial.path / "task_info.json")
        if isinstance(info, dict):
            return info
    return {"task": trial.task, "robot": trial.robot}


def _actions_json(data: Any, path: Path) -> dict[int, str]:
    try:
        if isinstance(data, dict):
            return {int(k): str(v) for k, v in data.items()}
        if isinstance(data, list):
            return {int(item["id"]): str(item["name"]) for item in data}
    except (KeyError, TypeError, ValueError):
        pass
    raise TrialError(f"{path}: expected {{\"<id>\": \"<name>\"}} or [{{\"id\": 0, \"name\": \"...\"}}]")


def action_names(folder: Path, trials: Sequence[Trial]) -> tuple[dict[int, str], str]:
    """Action id -> name, and where the names came from."""
    for where in [*(t.path for t in trials if t.path is not None and t.path.is_dir()), folder]:
        path = where / "actions.json"
        data = _json(path)
        if data is not None:
            return _actions_json(data, path), str(path)
    task = _trial_info(trials[0]).get("task")
    if task:
        try:
            bundled = load_task(str(task))
        except TaskmonError:
            bundled = None
        if bundled is not None:
            return {a.id: a.name for a in bundled.actions}, f"the actions of the bundled task {task!r} (task_info.json)"
    return {}, "no names in the data (no actions.json, no bundled task in task_info.json)"


# -- measuring ----------------------------------------------------------------------------------------------
@dataclass
class _Segment:
    trial: Trial
    start: int
    end: int  # inclusive

    @property
    def times(self) -> np.ndarray:
        return self.trial.frame_times[self.start:self.end + 1] - self.trial.frame_times[self.start]


def _segments(trials: Sequence[Trial]) -> tuple[list[int], dict[int, list[_Segment]], set[tuple[int, int]],
                                                 list[int], list[int]]:
    order: list[int] = []
    segments: dict[int, list[_Segment]] = {}
    edges: set[tuple[int, int]] = set()
    starts: list[int] = []
    ends: list[int] = []
    for trial in trials:
        runs = trial.action_segments()
        if not runs:
            continue
        for k, (action_id, start, end) in enumerate(runs):
            if action_id not in segments:
                order.append(action_id)
                segments[action_id] = []
            segments[action_id].append(_Segment(trial, start, end))
            if k:
                edges.add((runs[k - 1][0], action_id))
        starts.append(runs[0][0])
        ends.append(runs[-1][0])
    return order, segments, edges, starts, ends


def _gripper_expectation(name: str, segments: list[_Segment], fps: float) -> list[str]:
    """YAML lines of the gripper expectation an action's nominal segments support (or none)."""
    finals: set[float] = set()
    settles: list[float] = []
    durations: list[float] = []
    for seg in segments:
        values = seg.trial.per_frame("gripper")
        if values is None:
            return []
        g = np.asarray(values[seg.start:seg.end + 1, 0], dtype=np.float64)
        if not np.all(np.isfinite(g)):
            return []
        final = float(np.round(g[-1] * 2) / 2)
        if final not in _GRIPPER_STATES:
            return []
        finals.add(final)
        off = np.flatnonzero(np.abs(g - final) > 0.1)
        times = seg.times
        settles.append(float(times[off[-1] + 1]) if len(off) else 0.0)
        durations.append(float(times[-1]) + 1.0 / fps)
    if len(finals) != 1:
        return []
    state = finals.pop()
    word, above, below = _GRIPPER_STATES[state]
    n = len(segments)
    runs = f"{n} nominal runs of the action"
    bounds = []
    if above is not None:
        bounds.append(f"above: {above}")
    if below is not None:
        bounds.append(f"below: {below}")
    band = "  # gripper states -0.5 open, 0 partly closed, +0.5 closed: half way to the next one"
    settle = max(settles)
    if settle <= HOLD_FRACTION * min(durations):
        lines = [f"      - name: {name}_gripper_{word}",
                 "        signal: gripper",
                 *(f"        {b}{band}" for b in bounds)]
        if settle > 0:
            after = _ceil(settle + 1.0 / fps)
            lines.append(f"        after_s: {_num(after)}  # latest settling over {runs} "
                         f"({settle:.3f} s) plus one frame")
        lines.append(f"        description: The gripper stays {word.replace('_', ' ')} (as in all {runs}).")
        return lines
    within = _ceil((settle + 1.0 / fps) * (1 + DURATION_MARGIN))
    return [f"      - name: {name}_gripper_becomes_{word}",
            "        signal: gripper",
            *(f"        {b}{band}" for b in bounds),
            "        when: eventually",
            f"        within_s: {_num(within)}  # latest time it got there over {runs} ({settle:.3f} s) "
            f"plus one frame, plus {DURATION_MARGIN:.0%}",
            f"        description: The gripper becomes {word.replace('_', ' ')} (as in all {runs})."]


def _tared_wrench(trial: Trial) -> np.ndarray | None:
    values = trial.per_frame(WRENCH)
    if values is None:
        return None
    values = np.asarray(values, dtype=np.float64)
    finite = np.flatnonzero(np.all(np.isfinite(values), axis=1))
    if not len(finite):
        return None
    return values - values[finite[0]]


def _wrench_ranges(order: list[int], segments: dict[int, list[_Segment]]) -> dict[int, np.ndarray] | None:
    """Per action, (6, 2) min and max of each tared wrench axis over every nominal frame (None: no wrench)."""
    tared: dict[str, np.ndarray | None] = {}
    out: dict[int, np.ndarray] = {}
    for action_id in order:
        lo = np.full(6, np.inf)
        hi = np.full(6, -np.inf)
        for seg in segments[action_id]:
            if seg.trial.name not in tared:
                tared[seg.trial.name] = _tared_wrench(seg.trial)
            values = tared[seg.trial.name]
            if values is None:
                return None
            part = values[seg.start:seg.end + 1]
            part = part[np.all(np.isfinite(part), axis=1)]
            if len(part):
                lo = np.minimum(lo, part.min(axis=0))
                hi = np.maximum(hi, part.max(axis=0))
        out[action_id] = np.stack([lo, hi], axis=1)
    return out


def _wrench_expectations(action_id: int, name: str, names: dict[int, str], ranges: dict[int, np.ndarray],
                         n: int) -> list[str]:
    """At most one 'above' and one 'below' tared wrench bound: the axis that best separates the action."""
    mine = ranges[action_id]
    lines: list[str] = []
    for direction in ("above", "below"):
        best: tuple[float, int, int] | None = None  # (nearest gap relative to the minimum, axis, other action)
        for axis in range(6):
            minimum = MIN_FORCE_GAP if axis < 3 else MIN_TORQUE_GAP
            lo, hi = mine[axis]
            if not (math.isfinite(lo) and math.isfinite(hi)):
                continue
            gaps = [(lo - r[axis][1] if direction == "above" else r[axis][0] - hi, other)
                    for other, r in ranges.items() if other != action_id]
            gaps = [(gap, other) for gap, other in gaps if math.isfinite(gap) and gap >= minimum]
            if not gaps:
                continue
            nearest, other = min(gaps)  # the nearest action on that side sets the bound
            if best is None or nearest / minimum > best[0]:
                best = (nearest / minimum, axis, other)
        if best is None:
            continue
        _, axis, other = best
        lo, hi = mine[axis]
        unit = "N" if axis < 3 else "N m"
        signal = f"wrench.{WRENCH_AXES[axis]}"
        if direction == "above":
            their = ranges[other][axis][1]
            bound = _floor(lo - (lo - their) / 2)
            origin = (f"min over {n} nominal trials ({lo:.2f} {unit}) minus half the gap to '{names[other]}' "
                      f"(max {their:.2f} {unit})")
        else:
            their = ranges[other][axis][0]
            bound = _ceil(hi + (their - hi) / 2)
            origin = (f"max over {n} nominal trials ({hi:.2f} {unit}) plus half the gap to '{names[other]}' "
                      f"(min {their:.2f} {unit})")
        word = "high" if direction == "above" else "low"
        lines += [f"      - name: {name}_{WRENCH_AXES[axis]}_{word}",
                  f"        signal: {signal}",
                  f"        {direction}: {_num(bound)}  # {origin}",
                  "        tare: true  # minus the reading at the trial start (a force-torque sensor's bias)",
                  f"        description: Tared {signal} stays {direction} {_num(bound)} {unit}, as in every nominal "
                  f"trial and unlike '{names[other]}'."]
    used = {line.split("signal: wrench.", 1)[1] for line in lines if "signal: wrench." in line}
    for axis in range(3):
        lo, hi = mine[axis]
        if WRENCH_AXES[axis] in used or not (math.isfinite(lo) and math.isfinite(hi)):
            continue
        margin = max(STEADY_MARGIN, (hi - lo) / 2)
        signal = f"wrench.{WRENCH_AXES[axis]}"
        word = "steady" if hi - lo <= STEADY_WIDTH else "band"
        lines += [f"      - name: {name}_{WRENCH_AXES[axis]}_{word}",
                  f"        signal: {signal}",
                  f"        above: {_num(_floor(lo - margin))}  # min over {n} nominal trials ({lo:.2f} N) minus "
                  f"max({STEADY_MARGIN:g} N, half the nominal range)",
                  f"        below: {_num(_ceil(hi + margin))}  # max over {n} nominal trials ({hi:.2f} N) plus the same",
                  "        tare: true  # minus the reading at the trial start (a force-torque sensor's bias)",
                  f"        description: Tared {signal} stays in its nominal band (no unexpected push or contact)."]
    return lines


def _camera_motion(segments: list[_Segment], robot: RobotModel | None, camera_frame: str | None) -> str | None:
    """'static', 'moving' or 'any' from the camera poses over the action's nominal segments (None: unknown)."""
    verdicts: set[bool] = set()
    for seg in segments:
        poses = seg.trial.camera_poses
        if poses is not None:
            poses = poses[seg.start:seg.end + 1]
        elif robot is not None and camera_frame and seg.trial.joint_names:
            joints = seg.trial.per_frame("joint_positions")
            if joints is None:
                return None
            qs = robot.configurations(joints[seg.start:seg.end + 1], seg.trial.joint_names)
            poses = robot.camera_trajectory(qs, camera_frame)
        else:
            return None
        first = poses[0]
        moved = np.linalg.norm(poses[:, :3, 3] - first[:3, 3], axis=1).max()
        rel = np.einsum("ij,tjk->tik", first[:3, :3].T, poses[:, :3, :3])
        cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)
        turned = float(np.degrees(np.arccos(cos)).max())
        verdicts.add(moved > STATIC_TRANSLATION_M or turned > STATIC_ROTATION_DEG)
    if verdicts == {False}:
        return "static"
    if verdicts == {True}:
        return "moving"
    return "any"


def _seen_objects(segments: list[_Segment]) -> list[str]:
    common: set[str] | None = None
    for seg in segments:
        seen = set()
        for obj, boxes in seg.trial.object_boxes.items():
            part = np.asarray(boxes[seg.start:seg.end + 1], dtype=np.float64)
            if len(part) and np.mean(np.all(np.isfinite(part), axis=1)) >= SEEN_FRACTION:
                seen.add(obj)
        common = seen if common is None else common & seen
    return sorted(common or [])


def _box_series(seg: _Segment, obj: str) -> np.ndarray:
    boxes = seg.trial.object_boxes.get(obj)
    if boxes is None:
        return np.full((seg.end - seg.start + 1, 4), np.nan)
    return np.asarray(boxes[seg.start:seg.end + 1], dtype=np.float64)


def _pair_values(seg: _Segment, subject: str, other: str, predicate: str) -> np.ndarray:
    """Per frame of the segment: the predicate's reading (NaN where a box is missing: no opinion)."""
    a, b = _box_series(seg, subject), _box_series(seg, other)
    out = np.full(len(a), np.nan)
    for k in range(len(a)):
        if np.all(np.isfinite(a[k])) and np.all(np.isfinite(b[k])):
            out[k] = fraction_inside(a[k], b[k]) if predicate == "inside" else box_gap(a[k], b[k])
    return out


def _settling(segs: list[_Segment], values: list[np.ndarray], holds: Any, fps: float) -> str | None:
    """'always' (with the latest settling time), 'at_end' or None: when the nominal readings hold."""
    settles, durations, ends = [], [], []
    for seg, v in zip(segs, values):
        seen = np.flatnonzero(np.isfinite(v))
        if not len(seen):
            return None
        ok = holds(v[seen])
        ends.append(bool(ok[-1]))
        off = seen[~ok]
        times = seg.times
        settles.append(float(times[off[-1] + 1]) if len(off) and off[-1] + 1 < len(times) else
                       (math.inf if len(off) else 0.0))
        durations.append(float(times[-1]) + 1.0 / fps)
    if max(settles) <= HOLD_FRACTION * min(durations):
        return "always"
    return "at_end" if all(ends) else None


def _object_expectations(name: str, segs: list[_Segment], objects: list[str], width: int, height: int,
                         fps: float) -> list[str]:
    """YAML lines of the object expectations (visible, inside, near, still) an action's nominal boxes support."""
    if not width or not height:
        return []
    n = len(segs)
    runs = f"{n} nominal runs of the action"
    margin_px = BOX_MARGIN * width
    lines: list[str] = []
    inside_pairs: set[frozenset[str]] = set()
    subjects = [o for o in objects if o != END_EFFECTOR]
    image = np.array([0.0, 0.0, width - 1.0, height - 1.0])
    for subject in subjects:  # boxed in every frame and in the image: a missing box means it left the view
        shares = []
        for seg in segs:
            boxes = _box_series(seg, subject)
            if not np.all(np.isfinite(boxes)):
                shares = []
                break
            shares.append(min(fraction_inside(b, image) for b in boxes))
        if not shares or min(shares) < INSIDE_MIN:
            continue
        bound = max(INSIDE_FLOOR, _floor(min(shares) - INSIDE_MARGIN, 1))
        lines += [f"      - name: {name}_{_name(subject, 'object')}_in_view",
                  f"        object: {subject}",
                  "        predicate: visible",
                  f"        fraction: {_num(bound)}  # min share of its box in the image over {runs} "
                  f"({min(shares):.2f}; boxed in every frame) minus {INSIDE_MARGIN:g}, not below {INSIDE_FLOOR:g}",
                  f"        description: The {subject} stays in view (boxed in every frame of all {runs})."]

    def timing(when: str, values: list[np.ndarray], holds: Any) -> tuple[list[np.ndarray], list[str], float]:
        """The readings the bound rests on, the YAML lines of the timing, and the after_s used."""
        if when == "at_end":
            last = [v[np.flatnonzero(np.isfinite(v))[-1:]] for v in values]
            return last, ["        when: at_end  # it holds at the end of all " + runs], 0.0
        settle = 0.0
        for seg, v in zip(segs, values):
            seen = np.flatnonzero(np.isfinite(v))
            off = seen[~holds(v[seen])]
            if len(off):
                settle = max(settle, float(seg.times[off[-1] + 1]))
        if settle <= 0:
            return values, [], 0.0
        after = _ceil(settle + 1.0 / fps)
        kept = [v[seg.times >= after - 1e-9] for seg, v in zip(segs, values)]
        return kept, [f"        after_s: {_num(after)}  # latest settling over {runs} ({settle:.3f} s) plus one "
                      f"frame"], after

    for subject in subjects:
        for other in objects:
            if other == subject:
                continue
            values = [_pair_values(seg, subject, other, "inside") for seg in segs]
            holds = (lambda v: v >= INSIDE_MIN)  # noqa: E731
            when = _settling(segs, values, holds, fps)
            if when is None:
                continue
            kept, timing_lines, _ = timing(when, values, holds)
            low = min(float(np.nanmin(v)) for v in kept if np.any(np.isfinite(v)))
            bound = max(INSIDE_FLOOR, _floor(low - INSIDE_MARGIN, 1))
            inside_pairs.add(frozenset((subject, other)))
            lines += [f"      - name: {name}_{_name(subject, 'object')}_in_{_name(other, 'object')}",
                      f"        object: {subject}",
                      "        predicate: inside",
                      f"        of: {other}",
                      f"        fraction: {_num(bound)}  # min share of its box inside {other}'s over {runs} "
                      f"({low:.2f}) minus {INSIDE_MARGIN:g}, not below {INSIDE_FLOOR:g}",
                      *timing_lines,
                      f"        description: The {subject} lies inside the {other} (as in all {runs})."]
    for subject in subjects:
        for other in objects:
            if other == subject or frozenset((subject, other)) in inside_pairs or (
                    other in subjects and other < subject):  # near is symmetric: one line per pair
                continue
            values = [_pair_values(seg, subject, other, "near") for seg in segs]
            holds = (lambda v: v <= NEAR_FRACTION * width)  # noqa: E731
            when = _settling(segs, values, holds, fps)
            if when is None:
                continue
            kept, timing_lines, _ = timing(when, values, holds)
            high = max(float(np.nanmax(v)) for v in kept if np.any(np.isfinite(v)))
            bound = _ceil(high + margin_px, 1)
            lines += [f"      - name: {name}_{_name(subject, 'object')}_near_{_name(other, 'object')}",
                      f"        object: {subject}",
                      "        predicate: near",
                      f"        to: {other}",
                      f"        within_px: {_num(bound)}  # max gap between the boxes over {runs} ({high:.1f} px) "
                      f"plus {BOX_MARGIN:.0%} of the {width} px image width",
                      *timing_lines,
                      f"        description: The {subject} stays at the {other} (as in all {runs})."]
    for subject in subjects:
        moves = []
        for seg in segs:
            boxes = _box_series(seg, subject)
            seen = np.flatnonzero(np.all(np.isfinite(boxes), axis=1))
            if not len(seen):
                moves = []
                break
            centres = np.array([centre(boxes[k]) for k in seen])
            moves.append(float(np.linalg.norm(centres - centres[0], axis=1).max()))
        if not moves or max(moves) > STILL_FRACTION * width:
            continue
        bound = _ceil(max(moves) + margin_px, 1)
        lines += [f"      - name: {name}_{_name(subject, 'object')}_still",
                  f"        object: {subject}",
                  "        predicate: still",
                  f"        within_px: {_num(bound)}  # max motion of its box centre over {runs} ({max(moves):.1f} "
                  f"px) plus {BOX_MARGIN:.0%} of the {width} px image width",
                  f"        description: The {subject} does not move (as in all {runs})."]
    return lines


# -- failure modes from labelled failed trials -------------------------------------------------------------------
def _violated(task: TaskModel, detectors: Sequence[Any], trial: Trial) -> set[str]:
    """The expectations violated anywhere in a trial (every failed action's evidence), by the expectations detector."""
    from taskmon.monitor.monitor import Monitor
    from taskmon.monitor.offline import run_monitor
    from taskmon.tracking.timeline import tracker_for

    names = task.expectation_names()
    monitor = Monitor(task, detectors, tracker_for(task, trial), trial_name=trial.name)
    run_monitor(monitor, trial, with_frames=False)
    return {key[4:] for _, features in monitor.failed_evidence for key in features
            if key.startswith("sig:") and key[4:] in names}


def _failure_modes(task: TaskModel, failed: Sequence[Trial], names: dict[int, str]) -> tuple[list[str], list[str]]:
    """YAML lines of a failure mode per labelled outcome of the failed trials, and notes.

    A mode's actions are those its labelled frames fall in; it ``persists`` when every one of its labelled
    failures lasts to the trial's end; its signatures are the drafted expectations that at least
    MODE_SIGNATURE_SHARE of its trials violate, else the video detector (nothing drafted caught it).
    """
    from taskmon.detectors.discovery import build_detectors

    by_class: dict[int, list[Trial]] = {}
    for trial in failed:
        if trial.actions is not None and trial.labels.anomalies:
            by_class.setdefault(int(trial.labels.outcome), []).append(trial)  # type: ignore[arg-type]
    if not by_class:
        return [], []
    detectors = build_detectors(task, only=["expectations"])
    for d in detectors:
        d.fitted = True  # rule-based: the YAML's bounds, nothing to fit
    video = any(d.type == "motion_expectation" for d in task.detectors)
    lines: list[str] = []
    notes: list[str] = []
    used: set[str] = set()
    for class_id in sorted(by_class):
        trials = by_class[class_id]
        label = trials[0].labels.outcome_name or f"failure_{class_id}"
        mode = _name(label, "failure")
        if mode in used:
            mode = f"{mode}_{class_id}"
        used.add(mode)
        actions: list[int] = []
        lasting = 0
        counts: dict[str, int] = {}
        for trial in trials:
            mask = trial.labels.frame_mask(trial.n_frames)
            for action_id in dict.fromkeys(int(a) for a in np.asarray(trial.actions)[mask]):
                if action_id in names and action_id not in actions:
                    actions.append(action_id)
            lasting += bool(mask[-1])
            for name in _violated(task, detectors, trial):
                counts[name] = counts.get(name, 0) + 1
        if not actions:
            continue
        k = len(trials)
        signatures = sorted((n for n, c in counts.items() if c >= MODE_SIGNATURE_SHARE * k),
                            key=lambda n: (-counts[n], n))
        origin = (f"expectations violated in at least {MODE_SIGNATURE_SHARE:.0%} of its {k} labelled trials "
                  f"(most often first)")
        if not signatures:
            signatures = ["motion_expectation"] if video else ["expectations"]
            origin = (f"no drafted expectation is violated in {MODE_SIGNATURE_SHARE:.0%} of its {k} labelled "
                      f"trials: left to the {'video detector' if video else 'expectations detector'}")
        order = {a: i for i, a in enumerate(names)}
        actions.sort(key=lambda a: order[a])
        persists = lasting == k
        lines += [f"  - name: {mode}  # the outcome_name of its labels",
                  f"    class_id: {class_id}  # the outcome id in its labels",
                  f"    actions: [{', '.join(names[a] for a in actions)}]  # the actions its labelled frames fall in",
                  f"    description: Drafted from {k} labelled failed trials ({trials[0].name}"
                  f"{', ...' if k > 1 else ''}); say what an operator should read.",
                  "    # recovery: what the operator should do",
                  f"    signatures: [{', '.join(signatures)}]  # {origin}",
                  f"    persists: {'true' if persists else 'false'}  # the labelled failure lasts to the trial's end "
                  f"in {lasting} of {k} trials"]
        notes.append(f"failure mode {mode} drafted from {k} labelled failed trials")
    return lines, notes


def _unlisted_failure(actions: Sequence[str]) -> list[str]:
    """YAML lines of the catch-all failure mode a draft without labelled failures gets.

    Nominal trials say what normal looks like, not how the task fails nor whether a failure lasts. The
    catch-all names any alarm and assumes that its effect lasts, as a dropped, knocked over or misplaced
    object does: the trial stays failed from the alarm on, and later actions are reported as its
    consequence (an operator checks before the robot goes on). Failures that pass (a push, an occlusion)
    are then held too long; listing them as their own modes with ``persists: false`` fixes that.
    """
    return [f"  - name: {UNLISTED_FAILURE}",
            f"    class_id: {UNLISTED_CLASS_ID}  # an outcome id your labels are not expected to use: change it to the "
            f"one they give such failures",
            f"    actions: [{', '.join(actions)}]  # every action",
            "    description: The monitor saw the task go wrong in a way this task lists no failure mode for.",
            "    recovery: Stop and check the scene before the robot goes on.",
            "    persists: true  # assumed: a failure in manipulation usually lasts (a dropped, knocked or misplaced "
            "object stays so); false holds only while the alarm lasts"]


# -- the robot ------------------------------------------------------------------------------------------------
def _urdf_file(spec: str, out_dir: Path) -> Path:
    if spec.startswith("bundled:"):
        return BUNDLED_DIR / f"{spec.split(':', 1)[1]}.urdf"
    path = Path(spec)
    return path if path.is_absolute() else out_dir / path


def _root_link(urdf: Path) -> str | None:
    try:
        root = ET.parse(urdf).getroot()
    except (ET.ParseError, OSError):
        return None
    links = [link.get("name") for link in root.findall("link")]
    children = {j.find("child").get("link") for j in root.findall("joint") if j.find("child") is not None}
    roots = [name for name in links if name not in children and name != "world"]
    return roots[0] if roots else None


def _end_effector(robot: RobotModel) -> str | None:
    frames = [f.name for f in robot.model.frames]
    for candidate in _EE_NAMES:
        if candidate in frames:
            return candidate
    matches = [f for f in frames if any(k in f.lower() for k in ("end_effector", "tool", "tcp", "hand"))]
    return matches[0] if matches else None


def _robot_spec(folder: Path, trials: Sequence[Trial], urdf: str | Path | None, out_dir: Path) -> tuple[str, str]:
    """The ``robot.urdf`` value (relative to the task file) and where it came from."""
    if urdf is not None:
        path = Path(urdf).resolve()
        if not path.exists():
            raise TaskmonError(f"--urdf {urdf}: no such file")
        return _relative(path, out_dir), "from --urdf"
    if (folder / "robot.urdf").exists():
        return _relative((folder / "robot.urdf").resolve(), out_dir), "robot.urdf at the dataset root"
    robot = _trial_info(trials[0]).get("robot")
    if robot and (BUNDLED_DIR / f"{robot}.urdf").exists():
        return f"bundled:{robot}", f"the bundled robot named in task_info.json ({robot})"
    raise TaskmonError(f"{folder}: no URDF: pass --urdf PATH, put robot.urdf at the dataset root, or name a "
                       f"bundled robot in task_info.json (bundled: "
                       f"{', '.join(sorted(p.stem for p in BUNDLED_DIR.glob('*.urdf')))})")


def _relative(path: Path, out_dir: Path) -> str:
    import os

    try:
        relative = os.path.relpath(path, out_dir.resolve())
    except ValueError:  # another drive
        return str(path)
    return str(path) if relative.startswith("..") else relative


# -- the draft ------------------------------------------------------------------------------------------------
def draft_task(trials_dir: str | Path, out: str | Path, *, mapping: str | Path | None = None,
               urdf: str | Path | None = None, task_name: str | None = None) -> Draft:
    """Draft a task YAML (to be written at ``out``) from the nominal trials of ``trials_dir``."""
    folder = Path(trials_dir)
    out = Path(out)
    out_dir = out.parent if str(out.parent) else Path(".")
    trials, notes = read_nominal_trials(folder, mapping)
    timed = [t for t in trials if t.actions is not None and len(t.actions)]
    if not timed:
        raise TrialError(f"{folder}: no trial has an action timeline (robot_actions.npy, or the mapping's "
                         f"'action' topic); init needs to know which action each frame belongs to")
    if len(timed) < len(trials):
        notes.append(f"{len(trials) - len(timed)} trials without an action timeline left out")
    trials = timed
    n = len(trials)
    order, segments, edges, starts, ends = _segments(trials)
    known_names, names_from = action_names(folder, trials)
    names = {i: _name(known_names.get(i, f"action_{i}"), "action") for i in order}
    if len(set(names.values())) < len(names):  # a name given to two ids: keep them apart
        names = {i: f"{names[i]}_{i}" for i in order}
    fps = float(np.median([t.fps for t in trials if math.isfinite(t.fps)]))
    modalities = [m for m in ("video", "joints", "wrench", "gripper", "tactile", "human_actions")
                  if all(has_modality(t, m) for t in trials)]
    info = _trial_info(trials[0])
    name = _name(task_name or info.get("task") or folder.name, "task")

    urdf_spec, urdf_from = _robot_spec(folder, trials, urdf, out_dir)
    robot_model: RobotModel | None = None
    try:
        robot_model = RobotModel(_urdf_file(urdf_spec, out_dir))
    except TaskmonError as exc:
        raise TaskmonError(f"robot.urdf {urdf_spec} ({urdf_from}): {exc}") from None
    base = _root_link(robot_model.urdf_path)
    ee = _end_effector(robot_model)
    camera_info = next((t.camera_info for t in trials if t.camera_info), None)
    camera_frame = camera_info.get("camera_frame") if camera_info else None
    if "video" in modalities and (camera_info is None or not camera_frame):
        modalities.remove("video")
        notes.append("the trials have video but no camera_info.json (K, width, height, camera_frame): the draft "
                     "leaves the video modality out")
    if not modalities:
        raise TrialError(f"{folder}: the trials share no modality (video, joints, wrench, gripper, tactile)")

    L: list[str] = [
        "# Drafted by `taskmon init` from nominal trials; review every line, then `taskmon validate` and `taskmon fit`.",
        f"# trials: {folder} ({n} nominal trials with an action timeline)",
        *(f"# {note}" for note in notes),
        "schema_version: 1  # the task YAML schema this draft follows",
        f"task: {name}" + ("  # from --task-name" if task_name else "  # from task_info.json" if info.get("task")
                           else "  # the dataset folder's name"),
        f"description: Drafted from {n} nominal trials in {folder.name}.",
        "robot:",
        f"  name: {_name(robot_model.name or 'robot', 'robot')}  # the URDF's robot name",
        f"  urdf: {urdf_spec}  # {urdf_from}",
    ]
    if base and robot_model.has_frame(base):
        L.append(f"  base_frame: {base}  # the URDF's root link")
    if ee:
        L.append(f"  end_effector_frame: {ee}  # a frame of the URDF named like an end effector: check it")
    else:
        L.append("  # end_effector_frame: no frame of the URDF is named like an end effector; name yours here")
    if "video" in modalities and camera_info is not None:
        K = np.asarray(camera_info["K"], dtype=np.float64)
        L += ["  camera:  # from camera_info.json",
              f"    frame: {camera_frame}",
              f"    width: {int(camera_info['width'])}  # camera_info.json width",
              f"    height: {int(camera_info['height'])}  # camera_info.json height",
              f"    intrinsics: {{fx: {K[0, 0]:.6g}, fy: {K[1, 1]:.6g}, cx: {K[0, 2]:.6g}, cy: {K[1, 2]:.6g}}}"
              f"  # camera_info.json K",
              f"    fps: {fps:.4g}  # median frame rate of the trials"]
        if not robot_model.has_frame(str(camera_frame)):
            notes.append(f"camera frame {camera_frame!r} of camera_info.json is not in the URDF")
    L.append(f"modalities: [{', '.join(modalities)}]  # recorded by every nominal trial")
    L.append(f"# action names: {names_from}")
    L.append("actions:")

    durations = action_lengths(trials)
    ranges = _wrench_ranges(order, segments) if "wrench" in modalities else None
    width = int(camera_info["width"]) if camera_info else 0
    height = int(camera_info["height"]) if camera_info else 0
    for action_id in order:
        segs = segments[action_id]
        lengths = durations.get(action_id, [])
        lo, hi = min(lengths), max(lengths)
        a = names[action_id]
        L += [f"  - id: {action_id}  # in robot_actions.npy",
              f"    name: {a}",
              f"    # ran {len(segs)} times in {n} nominal trials, {lo:.2f} to {hi:.2f} s",
              f"    duration: {{min: {_num(_floor(lo * (1 - DURATION_MARGIN)))}, max: "
              f"{_num(_ceil(hi * (1 + DURATION_MARGIN)))}}}  # nominal min minus {DURATION_MARGIN:.0%}, "
              f"max plus {DURATION_MARGIN:.0%}"]
        if "video" in modalities:
            objects = _seen_objects(segs)
            if objects:
                margin = max(1, round(ROI_MARGIN_FRACTION * width))
                L.append(f"    rois:  # objects object_boxes.json boxes in at least {SEEN_FRACTION:.0%} of this "
                         f"action's frames in every nominal trial; margin {ROI_MARGIN_FRACTION:.0%} of the "
                         f"{width} px image width")
                L += [f"      - {{name: {_name(o, 'object')}, objects: [{o}], axis: xy, margin: {margin}}}"
                      f"  # {ROI_MARGIN_FRACTION:.0%} of {width} px" for o in objects]
            motion = _camera_motion(segs, robot_model, camera_frame)
            L.append("    motions:")
            if motion is None:
                L.append("      camera: any  # no camera poses (camera_matrix.npy) nor joints to compute them")
            else:
                L.append(f"      camera: {motion}  # camera poses over {n} nominal trials: static when it moves less "
                         f"than {STATIC_TRANSLATION_M * 1000:g} mm and {STATIC_ROTATION_DEG:g} deg")
            L.append("      # scene: what moves where is learned by the motion_expectation detector; add "
                     "{roi: NAME, expected: none|some} to state it")
        exp: list[str] = []
        if "gripper" in modalities:
            exp += _gripper_expectation(a, segs, fps)
        if ranges is not None:
            exp += _wrench_expectations(action_id, a, names, ranges, n)
        if "video" in modalities:
            exp += _object_expectations(a, segs, _seen_objects(segs), width, height, fps)
        if exp:
            L.append("    expectations:")
            L += exp
    chain = [(order[k], order[k + 1]) for k in range(len(order) - 1)]
    L += ["action_graph:  # the transitions seen in the nominal trials",
          f"  start: [{', '.join(names[i] for i in dict.fromkeys(starts))}]",
          f"  end: [{', '.join(names[i] for i in dict.fromkeys(ends))}]"]
    if edges != set(chain):
        L.append("  edges:")
        L += [f"    - [{names[s]}, {names[d]}]" for s, d in sorted(edges, key=lambda e: (order.index(e[0]),
                                                                                        order.index(e[1])))]
    all_exp = [line.split("name: ", 1)[1] for line in L if line.startswith("      - name: ")]
    L += ["failure_modes:  # nominal trials cannot say how the task fails: one catch-all mode until you list yours",
          *_unlisted_failure([names[i] for i in order]),
          "# Replace it with the ways the task can fail; 'signatures' name the expectations above, the detectors",
          "# below or their checks (taskmon validate says which names exist). For example:",
          "#   - name: object_dropped",
          "#     class_id: 1  # the outcome id in the trials' labels",
          f"#     actions: [{names[order[-1]]}]",
          "#     description: What an operator should read.",
          f"#     signatures: [{', '.join(all_exp[:2]) or 'expectations'}]",
          "#     persists: true  # a dropped object stays dropped; false for failures that pass (a push)",
          "detectors:",
          "  - type: expectations  # the expectations above, the durations and the action order"]
    if "video" in modalities:
        L.append(f"  - type: motion_expectation  # what moves where in each action, learned from the nominal video; "
                 f"wants {MOTION_TRIALS} or more nominal training trials")
        if n < MOTION_TRIALS:
            notes.append(f"motion_expectation wants {MOTION_TRIALS} or more nominal training trials; {n} here")
    persist = _ceil(PERSISTENCE_FRAMES / fps)
    L += ["fusion:",
          "  strategy: max",
          f"  min_duration_s: {_num(persist)}  # {PERSISTENCE_FRAMES:g} frames at {fps:.4g} fps: an alarm must outlast "
          f"single-frame flicker",
          f"  target_trial_fpr: {TARGET_TRIAL_FPR:g}  # learned thresholds keep all but {TARGET_TRIAL_FPR:.0%} of "
          f"nominal trials quiet (trial-level calibration, docs/monitor.md)"]
    text = "\n".join(L) + "\n"
    task = parse_task(text, file=str(out))  # the draft must be a valid task; a problem here is a bug of init
    failed = read_failed_trials(folder) if mapping is None else []
    modes, mode_notes = _failure_modes(task, failed, names) if failed else ([], [])
    if modes:
        at = next(k for k, line in enumerate(L) if line.startswith("failure_modes:"))
        stub_end = L.index("detectors:")
        L[at:stub_end] = ["failure_modes:  # one per outcome of the labelled failed trials: review the names, "
                          "descriptions and signatures", *modes]
        notes += mode_notes
        text = "\n".join(L) + "\n"
        task = parse_task(text, file=str(out))
    return Draft(text=text, task=task, trials=n, notes=notes)
