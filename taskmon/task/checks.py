"""Cross-field checks of a task model that pydantic's per-field validation cannot do.

Each check yields (field path, message) so the loader can point at the line.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from taskmon.task.graph import start_actions, unreachable_actions
from taskmon.task.model import BoxROI, ObjectExpectation, ObjectROI, TaskModel

Finding = tuple[tuple[Any, ...], str]


def _unique(values: list[Any], field: str, path: tuple[Any, ...]) -> Iterator[Finding]:
    seen: dict[Any, int] = {}
    for i, value in enumerate(values):
        if value in seen:
            yield path + (i, field), f"duplicate {field} {value!r} (also at index {seen[value]})"
        else:
            seen[value] = i


def check_task(task: TaskModel) -> list[Finding]:
    """Every cross-field problem of the task, with the path of the offending field."""
    found: list[Finding] = []
    found += _unique([a.id for a in task.actions], "id", ("actions",))
    found += _unique([a.name for a in task.actions], "name", ("actions",))
    found += _unique([m.name for m in task.failure_modes], "name", ("failure_modes",))
    found += _unique([m.class_id for m in task.failure_modes], "class_id", ("failure_modes",))
    found += _unique([d.instance_name for d in task.detectors], "name", ("detectors",))
    names = {a.name for a in task.actions}
    cam = task.robot.camera

    for i, action in enumerate(task.actions):
        where = ("actions", i)
        d = action.duration
        if d.max is not None and d.min > d.max:
            found.append((where + ("duration", "min"),
                          f"duration min ({d.min}) must not exceed max ({d.max})"))
        roi_names = [r.name for r in action.rois]
        found += _unique(roi_names, "name", where + ("rois",))
        for j, roi in enumerate(action.rois):
            if isinstance(roi, BoxROI):
                x0, y0, x1, y1 = roi.box
                if x1 <= x0 or y1 <= y0:
                    found.append((where + ("rois", j, "box"), f"box {list(roi.box)} must have x1 > x0 and y1 > y0"))
                elif cam is not None and (x0 < 0 or y0 < 0 or x1 > cam.width or y1 > cam.height):
                    found.append((where + ("rois", j, "box"),
                                  f"box {list(roi.box)} lies outside the {cam.width}x{cam.height} image"))
                elif cam is None:
                    found.append((where + ("rois", j, "box"),
                                  "a fixed ROI box needs robot.camera (width and height) to be checked against"))
            elif isinstance(roi, ObjectROI) and "video" not in task.modalities:
                found.append((where + ("rois", j), "object ROIs need the 'video' modality"))
        for j, scene in enumerate(action.motions.scene):
            if scene.roi not in roi_names:
                found.append((where + ("motions", "scene", j, "roi"),
                              f"unknown region {scene.roi!r}; this action's rois are {roi_names}"))
        found += _unique([e.name for e in action.expectations], "name", where + ("expectations",))
        known = task.known_objects()
        for j, exp in enumerate(action.expectations):
            if isinstance(exp, ObjectExpectation):
                found += _object_references(exp, known, roi_names, action.rois, where + ("expectations", j))
                continue
            needs = _signal_modality(exp.signal)
            if needs not in task.modalities:
                found.append((where + ("expectations", j, "signal"),
                              f"signal {exp.signal!r} needs the {needs!r} modality, which the task does not list"))

    for i, mode in enumerate(task.failure_modes):
        for j, name in enumerate(mode.actions):
            if name not in names:
                found.append((("failure_modes", i, "actions", j),
                              f"unknown action {name!r}; the task's actions are {sorted(names)}"))
        for j, name in enumerate(mode.repaired_by):
            if name not in names:
                found.append((("failure_modes", i, "repaired_by", j),
                              f"unknown action {name!r}; the task's actions are {sorted(names)}"))

    graph = task.action_graph
    for i, (src, dst) in enumerate(graph.edges):
        for k, name in enumerate((src, dst)):
            if name not in names:
                found.append((("action_graph", "edges", i, k), f"unknown action {name!r}"))
    for field in ("start", "end"):
        for i, name in enumerate(getattr(graph, field)):
            if name not in names:
                found.append((("action_graph", field, i), f"unknown action {name!r}"))
    if not any(p[0] == "action_graph" for p, _ in found):
        missing = unreachable_actions(task)
        if missing:
            found.append((("action_graph",), f"actions {missing} cannot be reached from the start "
                          f"action(s) {start_actions(task)}"))

    if "video" in task.modalities and cam is None:
        found.append((("robot",), "the 'video' modality needs robot.camera (frame, size, intrinsics)"))
    if task.fusion.strategy == "k_of_n" and task.detectors and task.fusion.k > len(task.detectors):
        found.append((("fusion", "k"), f"k={task.fusion.k} exceeds the number of detectors ({len(task.detectors)})"))
    found += _unique([h.id for h in task.human_actions], "id", ("human_actions",))
    return found


def _object_references(exp: ObjectExpectation, known: list[str], roi_names: list[str], rois: list[Any],
                       where: tuple[Any, ...]) -> list[Finding]:
    """Unknown objects (or regions) named by an object expectation."""
    found: list[Finding] = []
    hint = "declare it under the task's objects: or in an object region"
    if exp.object not in known:
        found.append((where + ("object",), f"unknown object {exp.object!r}; the task's objects are {known} ({hint})"))
    boxes = [r.name for r in rois if isinstance(r, BoxROI)]
    for key in ("of", "to", "relative_to"):
        name = getattr(exp, key)
        if name is None or name in known or (key == "of" and name in boxes):
            continue
        if key == "of" and name in roi_names:
            found.append((where + (key,), f"region {name!r} follows objects; inside needs an object or a fixed-box "
                                          f"region ({boxes or 'this action has none'})"))
            continue
        extra = f" or this action's fixed-box regions {boxes}" if key == "of" and boxes else ""
        found.append((where + (key,), f"unknown object {name!r}; the task's objects are {known}{extra} ({hint})"))
    if exp.target is not None and exp.target == exp.object:
        found.append((where + ("object",), f"{exp.predicate} relates {exp.object!r} to itself"))
    return found


def _signal_modality(signal: str) -> str:
    if signal == "gripper":
        return "gripper"
    if signal.startswith("joint."):
        return "joints"
    if signal.startswith("tactile"):
        return "tactile"
    return "wrench"
