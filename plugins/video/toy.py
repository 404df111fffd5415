"""Tiny drawn pick-and-place trials for the classifier's tests and speed benchmark.

The project's simulator renders full scenes; tests of the sampler, the
crops and the trainer need something that builds in milliseconds and whose
failures are known to the pixel. A grey gripper carries a small package
from a source bin (left) to a destination bin (right) through the ARMBench
actions; a *deconstruction* splits the package while it is carried, an
*open* failure opens its lid while it is placed. Moving distractor blobs
in the upper middle of the image add clutter that an ROI crop removes.
"""

from __future__ import annotations

import numpy as np

from taskmon.task.loading import parse_task
from taskmon.task.model import TaskModel
from taskmon.trial.trial import GRIPPER, WRENCH, FrameSource, Labels, Stream, Trial

TOY_TASK_YAML = """
schema_version: 1
task: toy_pick_place
description: Drawn ARMBench-like pick and place for tests.
robot:
  name: toy
  urdf: "bundled:mobile_manipulator"
  camera: {frame: head_camera, width: 128, height: 96, fps: 10, intrinsics: {fx: 100, fy: 100, cx: 64, cy: 48}}
modalities: [video, wrench, gripper]
actions:
  - {id: 0, name: Idle, relevant: false}
  - id: 1
    name: Pick
    relevant: false
    rois: [{name: source, objects: [source_container, end_effector], axis: x, margin: 4}]
  - id: 2
    name: MoveDestination
    rois: [{name: source, objects: [source_container, end_effector], axis: x, margin: 4}]
  - id: 3
    name: Wait
    rois: [{name: destination, objects: [destination_container, end_effector], axis: x, margin: 4}]
  - id: 4
    name: Place
    rois: [{name: destination, objects: [destination_container, end_effector], axis: x, margin: 4}]
  - {id: 5, name: PostIdle, relevant: false}
failure_modes:
  - {name: deconstruction, class_id: 1, actions: [MoveDestination], description: The package came apart.}
  - {name: open, class_id: 2, actions: [Place], description: The package opened.}
"""

WIDTH, HEIGHT = 128, 96
SOURCE = (6, 58, 44, 92)
DESTINATION = (84, 58, 122, 92)
#: Nominal frames per action (Idle, Pick, MoveDestination, Wait, Place, PostIdle).
ACTION_FRAMES = (10, 14, 22, 10, 12, 8)


def toy_task() -> TaskModel:
    return parse_task(TOY_TASK_YAML, "toy_pick_place.yaml")


def _rect(img: np.ndarray, box: tuple[float, float, float, float], color: tuple[int, int, int]) -> None:
    x0, y0, x1, y1 = (int(round(v)) for v in box)
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, img.shape[1]), min(y1, img.shape[0])
    if x1 > x0 and y1 > y0:
        img[y0:y1, x0:x1] = color


def toy_trial(outcome: int, rng: np.random.Generator, name: str = "toy", fps: float = 10.0,
              lengths: tuple[int, ...] | None = None) -> Trial:
    """One drawn trial; ``outcome`` 0 nominal, 1 deconstruction, 2 open."""
    lengths = lengths or tuple(max(2, int(round(n * rng.uniform(0.75, 1.3)))) for n in ACTION_FRAMES)
    actions = np.concatenate([np.full(n, a, dtype=np.int64) for a, n in enumerate(lengths)])
    m = len(actions)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    src_x = 0.5 * (SOURCE[0] + SOURCE[2]) + rng.uniform(-4, 4)
    dst_x = 0.5 * (DESTINATION[0] + DESTINATION[2]) + rng.uniform(-4, 4)
    home = np.array([64.0, 12.0])
    color = np.array(rng.integers(150, 255, 3), dtype=np.uint8)
    color[rng.integers(0, 3)] = rng.integers(0, 60)
    onset = None
    if outcome == 1:
        onset = int(starts[2] + rng.integers(2, max(3, lengths[2] - 4)))
    elif outcome == 2:
        onset = int(starts[4] + rng.integers(1, max(2, lengths[4] - 3)))
    background = np.zeros((HEIGHT, WIDTH, 3), dtype=np.uint8)
    background[:] = (70, 80, 75)
    background += rng.integers(0, 25, (HEIGHT, WIDTH, 1), dtype=np.uint8)
    frames = np.empty((m, HEIGHT, WIDTH, 3), dtype=np.uint8)
    boxes = {k: np.full((m, 4), np.nan) for k in ("end_effector", "source_container", "destination_container",
                                                   "object")}
    blobs = rng.uniform([46, 4], [82, 40], (3, 2))
    blob_v = rng.uniform(-2, 2, (3, 2))
    carried_to = np.zeros(m, dtype=bool)
    for i in range(m):
        a = int(actions[i])
        s = (i - starts[a]) / max(lengths[a] - 1, 1)
        if a == 0:
            ee = home + s * (np.array([src_x, 40.0]) - home)
        elif a == 1:
            ee = np.array([src_x, 40.0 + 22.0 * np.sin(np.pi * s)])
        elif a == 2:
            ee = np.array([src_x + s * (dst_x - src_x), 40.0 - 10.0 * np.sin(np.pi * s)])
        elif a == 3:
            ee = np.array([dst_x, 40.0])
        elif a == 4:
            ee = np.array([dst_x, 40.0 + 20.0 * np.sin(0.5 * np.pi * s)])
        else:
            ee = np.array([dst_x, 60.0]) + s * (home - np.array([dst_x, 60.0]))
        img = background.copy()
        _rect(img, SOURCE, (120, 90, 60))
        _rect(img, DESTINATION, (60, 90, 130))
        for b in range(3):
            p = blobs[b] + blob_v[b] * i
            p[0] = 46 + (p[0] - 46) % 36
            p[1] = 4 + (p[1] - 4) % 36
            if b == 0:  # a lid-like strip in the clutter: only crops keep it out of view
                _rect(img, (p[0], p[1], p[0] + 12, p[1] + 2), (235, 235, 235))
            else:
                _rect(img, (p[0], p[1], p[0] + 6, p[1] + 6), tuple(int(v) for v in rng.integers(80, 255, 3)))
        held = a in (2, 3) or (a == 1 and s > 0.5) or (a == 4 and s < 0.8)
        carried_to[i] = held
        if held:
            obj_c = ee + np.array([0.0, 9.0])
        elif a >= 4 or a == 5:
            obj_c = np.array([dst_x, 84.0])
        else:
            obj_c = np.array([src_x, 84.0])
        ox0, oy0 = obj_c - 5
        ox1, oy1 = obj_c + 5
        split = outcome == 1 and onset is not None and i >= onset
        opened = outcome == 2 and onset is not None and i >= onset
        if split:
            gap = min(1 + (i - onset) // 3, 3)
            _rect(img, (ox0 - gap, oy0, obj_c[0] - 1 - gap, oy1 + gap), tuple(int(v) for v in color))
            _rect(img, (obj_c[0] + 1 + gap, oy0 + gap, ox1 + gap, oy1 + 2 * gap), tuple(int(v) for v in color))
            boxes["object"][i] = (ox0 - gap, oy0, ox1 + gap, oy1 + 2 * gap)
        else:
            _rect(img, (ox0, oy0, ox1, oy1), tuple(int(v) for v in color))
            if opened:
                lid = tuple(int(v) for v in (0.5 * color.astype(float) + 120))
                _rect(img, (ox0 - 2, oy0 - 2, ox1 + 2, oy0), lid)
            boxes["object"][i] = (ox0, oy0, ox1, oy1)
        _rect(img, (ee[0] - 6, ee[1] - 4, ee[0] + 6, ee[1] + 3), (200, 200, 205))
        noise = rng.normal(0.0, 10.0, img.shape)
        frames[i] = np.clip(img + noise, 0, 255).astype(np.uint8)
        boxes["end_effector"][i] = (ee[0] - 6, ee[1] - 4, ee[0] + 6, ee[1] + 3)
        boxes["source_container"][i] = SOURCE
        boxes["destination_container"][i] = DESTINATION
    times = np.arange(m) / fps
    load = carried_to.astype(np.float64)
    if outcome == 1 and onset is not None:
        load[onset:] *= 0.5  # half the package fell off
    wrench = np.zeros((m, 6))
    wrench[:, 2] = -9.81 * 0.4 * load + rng.normal(0, 0.2, m)
    gripper = np.where(carried_to, 0.5, -0.5)[:, None]
    anomalies = [(onset, m - 1)] if onset is not None else []
    names = {0: "nominal", 1: "deconstruction", 2: "open"}
    return Trial(name=name, frame_times=times, frames=FrameSource.from_array(frames, name),
                 streams={WRENCH: Stream(times, wrench), GRIPPER: Stream(times, gripper)}, actions=actions,
                 object_boxes=boxes, labels=Labels(outcome=outcome, outcome_name=names[outcome], anomalies=anomalies),
                 task="toy_pick_place")


def toy_dataset(n: int, seed: int = 0, failure_share: float = 0.5) -> list[Trial]:
    """``n`` trials, about ``failure_share`` of them failed (split equally over the two modes)."""
    rng = np.random.default_rng(seed)
    trials = []
    for k in range(n):
        u = rng.random()
        outcome = 0 if u >= failure_share else (1 if u < failure_share / 2 else 2)
        trials.append(toy_trial(outcome, rng, name=f"toy_{seed}_{k:04d}"))
    return trials
