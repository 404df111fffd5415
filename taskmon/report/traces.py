"""Physical signals behind the scores, recorded frame by frame for the report's evidence plots.

A detector that compares a physical quantity with a bound or a nominal
band may say so on every frame, additively, in its score details:
``ScoreDetails.extras["traces"]`` is a list of dicts, one per quantity it
checked on this frame::

    {"name": "book_weight",          # the expectation or region check (what a signature names)
     "label": "wrench.fz",           # what was measured, as the operator reads it
     "value": 1.2, "unit": "N",      # the reading, in physical units
     "above": 3.0, "below": None,    # a bound from the task YAML (either, both or none)
     "when": "always",               # for a bound: always (the default), eventually or at_end
     "mean": None, "spread": None,   # or a nominal band learned from nominal trials (mean +- spread)
     "box": [x0, y0, x1, y1], "size": [w, h],  # optional: the region measured, in an image of that size
     "objects": {"item": [x0, y0, x1, y1], ...}}  # optional: the object boxes the check read (same image)

Object expectations (``taskmon_plugins.expectations.objects``) give the
predicate's own number (inside fraction, gap in px, displacement in px)
against its threshold as a bound, and under ``objects`` the boxes of the
object and of the container, region or object it is compared with; the
report draws those on the key frames of a failure whose evidence the
check is.

:class:`TraceRecorder` (the monitor owns one per trial) collects these into
one :class:`~taskmon.report.model.SignalTrace` per (detector, name), with a
bounded number of samples (halved by keeping every other one when full, so
a long stream keeps its whole span at a coarser step).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from taskmon.common import NOMINAL
from taskmon.report.model import Report, SignalTrace

#: The ScoreDetails.extras key detectors put their traces under.
TRACES_KEY = "traces"
#: Samples kept per trace before it is halved.
MAX_SAMPLES = 4000


def _number(value: Any) -> float | None:
    try:
        out = float(value)
    except (TypeError, ValueError):
        return None
    return out if math.isfinite(out) else None


@dataclass
class _Series:
    detector: str
    name: str
    label: str
    unit: str
    kind: str
    when: str | None = None
    step: int = 1  # keep one frame in ``step``
    seen: int = 0
    times: list[float] = field(default_factory=list)
    values: list[float | None] = field(default_factory=list)
    lower: list[float | None] = field(default_factory=list)
    upper: list[float | None] = field(default_factory=list)
    mean: list[float | None] = field(default_factory=list)
    boxes: dict[int, list[float]] = field(default_factory=dict)
    objects: dict[int, dict[str, list[float]]] = field(default_factory=dict)
    size: list[int] | None = None
    actions: list[str] = field(default_factory=list)

    def add(self, t: float, frame: int, item: Mapping[str, Any], action: str | None) -> None:
        self.seen += 1
        if (self.seen - 1) % self.step:
            return
        value = _number(item.get("value"))
        mean, spread = _number(item.get("mean")), _number(item.get("spread"))
        above, below = _number(item.get("above")), _number(item.get("below"))
        if mean is not None:
            width = abs(spread) if spread is not None else 0.0
            above, below = mean - width, mean + width
        self.times.append(float(t))
        self.values.append(value)
        self.lower.append(above)
        self.upper.append(below)
        self.mean.append(mean)
        box = item.get("box")
        if isinstance(box, (list, tuple)) and len(box) == 4 and all(_number(v) is not None for v in box):
            self.boxes[int(frame)] = [float(v) for v in box]
        named = item.get("objects")
        if isinstance(named, Mapping):
            found = {str(k): [float(v) for v in b] for k, b in named.items()
                     if isinstance(b, (list, tuple)) and len(b) == 4 and all(_number(v) is not None for v in b)}
            if found:
                self.objects[int(frame)] = found
        if int(frame) in self.boxes or int(frame) in self.objects:
            size = item.get("size")
            if isinstance(size, (list, tuple)) and len(size) == 2:
                self.size = [int(size[0]), int(size[1])]
        if action and action not in self.actions:
            self.actions.append(action)
        if len(self.times) > MAX_SAMPLES:
            self.step *= 2
            for name in ("times", "values", "lower", "upper", "mean"):
                setattr(self, name, getattr(self, name)[::2])
            keep = sorted(self.boxes)[::2]
            self.boxes = {k: self.boxes[k] for k in keep}
            keep = sorted(self.objects)[::2]
            self.objects = {k: self.objects[k] for k in keep}

    def trace(self) -> SignalTrace:
        return SignalTrace(detector=self.detector, name=self.name, label=self.label, unit=self.unit,
                           kind=self.kind, when=self.when, times=self.times, values=self.values, lower=self.lower,
                           upper=self.upper, mean=self.mean if self.kind == "band" else [],
                           boxes={str(k): v for k, v in self.boxes.items()},
                           objects={str(k): v for k, v in self.objects.items()}, image_size=self.size,
                           actions=self.actions, frames_per_sample=self.step)


class TraceRecorder:
    """Collects the ``traces`` of every detector's score details over one trial."""

    def __init__(self) -> None:
        self._series: dict[tuple[str, str], _Series] = {}
        self.malformed = 0

    def add(self, detector: str, t: float, frame: int, extras: Mapping[str, Any], action: str | None) -> None:
        items = extras.get(TRACES_KEY) if isinstance(extras, Mapping) else None
        if not items:
            return
        if not isinstance(items, (list, tuple)):
            self.malformed += 1
            return
        for item in items:
            if not isinstance(item, Mapping) or not isinstance(item.get("name"), str):
                self.malformed += 1
                continue
            key = (detector, item["name"])
            series = self._series.get(key)
            if series is None:
                kind = "band" if item.get("mean") is not None else "bound"
                when = item.get("when")
                series = self._series[key] = _Series(detector, item["name"], str(item.get("label") or item["name"]),
                                                     str(item.get("unit") or ""), kind,
                                                     when if isinstance(when, str) else None)
            series.add(t, frame, item, action)

    def traces(self) -> list[SignalTrace]:
        return [s.trace() for s in self._series.values()]


def region_boxes(report: Report, frame: int) -> list[tuple[SignalTrace, list[float]]]:
    """(trace, box in its image's pixels) of every region measured on ``frame``."""
    key = str(frame)
    return [(tr, tr.boxes[key]) for tr in report.traces if key in tr.boxes]


def object_boxes(report: Report, frame: int) -> list[tuple[SignalTrace, dict[str, list[float]]]]:
    """(trace, {object: box in its image's pixels}) of every object check that read boxes on ``frame``."""
    key = str(frame)
    return [(tr, tr.objects[key]) for tr in report.traces if key in tr.objects]


def deviating_region(report: Report, frame: int, time: float) -> str | None:
    """After a failure's onset: the region check (trace name) whose statistic is farthest out of its band."""
    failed = [a for a in report.actions if a.verdict != NOMINAL and a.onset is not None
              and a.onset - 1e-9 <= time <= a.end + 1e-9 and a.consequence_of is None]
    if not failed:
        return None
    best, worst = None, 0.0
    for tr, _ in region_boxes(report, frame):
        if tr.kind != "band" or not tr.times:
            continue
        i = int(np.clip(np.searchsorted(tr.times, time + 1e-9) - 1, 0, len(tr.times) - 1))
        v, m, lo, hi = tr.values[i], tr.mean[i] if tr.mean else None, tr.lower[i], tr.upper[i]
        if v is None or m is None or lo is None or hi is None:
            continue
        spread = max(hi - m, 1e-9)
        z = (v - m) / spread if tr.name.startswith("unexpected") else (m - v) / spread
        if z > worst:
            best, worst = tr.name, z
    return best if worst > 1.0 else None
