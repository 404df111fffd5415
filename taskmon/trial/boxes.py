"""Geometry of object boxes ([x0, y0, x1, y1] in pixels, as ``object_boxes.json`` holds them).

The object expectations (``inside``, ``near``, ``moved``, ``still``) compare boxes with these
functions when they check a trial, and ``taskmon init`` with the same functions when it drafts
those expectations from nominal trials, so a drafted bound means what the check reads.
"""

from __future__ import annotations

import math

import numpy as np

_EPS = 1e-9


def box_area(box: np.ndarray) -> float:
    return max(box[2] - box[0], 0.0) * max(box[3] - box[1], 0.0)


def fraction_inside(box: np.ndarray, outer: np.ndarray) -> float:
    """Share of ``box``'s area inside ``outer`` (a degenerate box: 1 if its centre is inside, else 0)."""
    area = box_area(box)
    if area <= _EPS:
        cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
        return float(outer[0] <= cx <= outer[2] and outer[1] <= cy <= outer[3])
    w = max(min(box[2], outer[2]) - max(box[0], outer[0]), 0.0)
    h = max(min(box[3], outer[3]) - max(box[1], outer[1]), 0.0)
    return float(w * h / area)


def box_gap(a: np.ndarray, b: np.ndarray) -> float:
    """Distance in pixels between two boxes (0 when they touch or overlap)."""
    dx = max(b[0] - a[2], a[0] - b[2], 0.0)
    dy = max(b[1] - a[3], a[1] - b[3], 0.0)
    return float(math.hypot(dx, dy))


def centre(box: np.ndarray) -> np.ndarray:
    """The box's centre (x, y)."""
    return np.array([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2])
