"""Per-action regions of interest: where in the image a failure of this action shows.

Thesis section 6.2.3: while the robot moves an object out of the source
container, what matters is the source container and the gripper; while it
places, the destination container. The task YAML says so per action
(``Action.rois``): a fixed box, or named objects whose boxes (from the
trial's ``object_boxes``) are united across the action's frames along an
axis. The crop is constant within one run of an action, so the clip does
not jitter with the detector's boxes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np
from taskmon_plugins.video.sampling import segments

from taskmon.errors import TaskModelError
from taskmon.task.model import Action, BoxROI, ObjectROI, TaskModel

Box = tuple[int, int, int, int]  # x0, y0, x1, y1 in pixels, exclusive end


def _clip_box(x0: float, y0: float, x1: float, y1: float, width: int, height: int) -> Box | None:
    bx0, by0 = int(max(0, np.floor(x0))), int(max(0, np.floor(y0)))
    bx1, by1 = int(min(width, np.ceil(x1))), int(min(height, np.ceil(y1)))
    if bx1 - bx0 < 2 or by1 - by0 < 2:
        return None
    return bx0, by0, bx1, by1


def object_roi_box(roi: ObjectROI, boxes: Mapping[str, np.ndarray], width: int, height: int) -> Box | None:
    """Union of the named objects' boxes over the given frames, along the ROI's axis, plus margin.

    ``boxes[name]`` is (K, 4) for the K frames of the action; NaN rows
    (object unseen) are ignored. None when no object was seen at all.
    """
    rows = []
    for name in roi.objects:
        values = boxes.get(name)
        if values is None:
            continue
        values = np.asarray(values, dtype=np.float64).reshape(-1, 4)
        values = values[np.all(np.isfinite(values), axis=1)]
        if len(values):
            rows.append(values)
    if not rows:
        return None
    found = np.concatenate(rows)
    x0, y0 = float(found[:, 0].min()), float(found[:, 1].min())
    x1, y1 = float(found[:, 2].max()), float(found[:, 3].max())
    if roi.axis == "x":
        y0, y1 = 0.0, float(height)
    elif roi.axis == "y":
        x0, x1 = 0.0, float(width)
    m = roi.margin
    return _clip_box(x0 - m, y0 - m, x1 + m, y1 + m, width, height)


def roi_box(roi: BoxROI | ObjectROI, boxes: Mapping[str, np.ndarray], width: int, height: int) -> Box | None:
    if isinstance(roi, BoxROI):
        return _clip_box(*roi.box, width, height)
    return object_roi_box(roi, boxes, width, height)


def union(found: Sequence[Box]) -> Box | None:
    if not found:
        return None
    return (min(b[0] for b in found), min(b[1] for b in found), max(b[2] for b in found), max(b[3] for b in found))


def action_crop_rois(task: TaskModel, selection: Mapping[str, Sequence[str]] | None = None
                     ) -> dict[int, list[BoxROI | ObjectROI]]:
    """The ROIs each action's crop unites: all of the action's ROIs, or those named in ``selection``.

    ``selection`` maps action names to ROI names (the detector config's
    ``rois``); an unknown name is a configuration error naming both.
    """
    selection = dict(selection or {})
    for name in selection:
        if task.action_by_name(name) is None:
            raise TaskModelError(f"video_classifier config rois: task {task.task!r} has no action {name!r}")
    out: dict[int, list[BoxROI | ObjectROI]] = {}
    for action in task.actions:
        chosen = _select(action, selection.get(action.name))
        if chosen:
            out[action.id] = chosen
    return out


def _select(action: Action, names: Sequence[str] | None) -> list[BoxROI | ObjectROI]:
    if names is None:
        return list(action.rois)
    by_name = {r.name: r for r in action.rois}
    missing = [n for n in names if n not in by_name]
    if missing:
        raise TaskModelError(f"video_classifier config rois.{action.name}: action {action.name!r} has no ROI "
                             f"named {', '.join(map(repr, missing))} (it has {sorted(by_name) or 'none'})")
    return [by_name[n] for n in names]


def segment_box(rois: Sequence[BoxROI | ObjectROI], boxes: Mapping[str, np.ndarray], width: int,
                height: int) -> Box:
    """The crop of one run of an action: union of its ROIs, the full frame when none applies."""
    found = [b for b in (roi_box(r, boxes, width, height) for r in rois) if b is not None]
    return union(found) or (0, 0, width, height)


def crop_boxes(actions: np.ndarray | None, n_frames: int, rois: Mapping[int, Sequence[BoxROI | ObjectROI]],
               object_boxes: Mapping[str, np.ndarray], width: int, height: int,
               scale: float = 1.0) -> np.ndarray:
    """(M, 4) int crop box of every frame: the box of the action run it belongs to.

    ``object_boxes`` are in the original image's pixels; ``width``/``height``
    are of the (possibly downscaled by ``scale``) frames the crop applies to.
    """
    out = np.tile(np.array([0, 0, width, height], dtype=np.int64), (n_frames, 1))
    if actions is None or not rois:
        return out
    for action_id, start, end in segments(actions):
        if action_id not in rois:
            continue
        part = {name: np.asarray(v, dtype=np.float64)[start:end + 1] * scale for name, v in object_boxes.items()}
        out[start:end + 1] = segment_box(rois[action_id], part, width, height)
    return out


def crop_resize(frame: np.ndarray, box: Sequence[int], size: int) -> np.ndarray:
    """Crop ``frame`` (H, W, 3) to ``box`` and resize to ``size`` x ``size`` (area interpolation)."""
    x0, y0, x1, y1 = (int(v) for v in box)
    part = frame[y0:y1, x0:x1]
    if part.size == 0:
        part = frame
    return cv2.resize(np.ascontiguousarray(part), (size, size), interpolation=cv2.INTER_AREA)


def buffer_scale(width: int, height: int, max_side: int) -> float:
    """Factor that brings a frame down to ``max_side`` pixels on its longer side (never up)."""
    return min(1.0, float(max_side) / float(max(width, height, 1)))


def downscale(frame: np.ndarray, scale: float) -> np.ndarray:
    """The frame as the classifier stores it: offline and online paths share this step exactly."""
    if scale >= 1.0:
        return np.ascontiguousarray(frame[..., :3])
    h, w = frame.shape[:2]
    size = (max(1, int(round(w * scale))), max(1, int(round(h * scale))))
    return cv2.resize(np.ascontiguousarray(frame[..., :3]), size, interpolation=cv2.INTER_AREA)
