"""A self-contained HTML rendering of a failure report, for the operator.

One file, ``report.html``, that opens anywhere from disk without a network
or a server. From the top:

- the verdict line, and the one clock the whole page uses (seconds since
  the trial's first frame, ``t = 3.80 s``; the recording's own clock is
  stated once beside it);
- one story per failure: the headline (failure mode, action, onset,
  confidence and whether it is calibrated), what to do (the task's
  recovery hint), the evidence as short sentences grouped per detector,
  the failure modes that were weighed and why not, and the later alarms
  folded in as its consequences; a nominal report says what was checked;
- the annotated video (``<video>``, WebM written by
  :mod:`taskmon.report.video`, next to the page), synchronised with the
  charts: clicking any chart seeks the video, and a playhead follows it on
  every chart;
- the evidence in physical units: each violated expectation's signal
  against its bound over the action (N, N·m, rad, ...), each deviating
  region's motion against its nominal mean +- spread, each violated
  object expectation's own number (inside fraction, gap or displacement in
  px) against its threshold, from the signal traces the detectors recorded
  (:mod:`taskmon.report.traces`);
- the action timeline, the normalised score per detector, key frames at
  and around the onset (regions drawn, the deviating one in red; the boxes
  of the objects a violated object expectation names, the object in red
  and what it is compared with in amber), what the
  classifiers looked at, the per-action table and the monitor's health.

The page's small script only wires the video to the charts; without it
(or without the video) everything still reads.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from taskmon.atomic import write_text
from taskmon.common import NOMINAL, UNKNOWN_FAILURE, UNMONITORED
from taskmon.report.model import ActionReport, Report, SignalTrace
from taskmon.report.traces import deviating_region, object_boxes, region_boxes
from taskmon.report.video import plays_in_browsers
from taskmon.trial.trial import Trial

#: Action band colours (colour-blind friendly, light enough for dark text).
PALETTE = ("#8ecae6", "#ffb703", "#90be6d", "#cdb4db", "#f4a261", "#a8dadc", "#e9c46a", "#b5e48c",
           "#ffc8dd", "#bde0fe", "#d4a373", "#c7f9cc")
DETECTOR_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22")
FAIL = "#d62828"
OK = "#2a9d8f"
MAX_KEY_FRAMES = 24
THUMB_WIDTH = 320

WIDTH, LEFT, RIGHT = 1000, 170, 20  # SVG geometry (viewBox units); LEFT fits a 22-character label at 13 px
LABEL_CHARS = 22


def esc(value: object) -> str:
    return html.escape("" if value is None else str(value), quote=True)


def _finite(value: float | None) -> bool:
    return value is not None and isinstance(value, (int, float)) and math.isfinite(value)


class _Axis:
    """Maps trial time to SVG x; tick labels on the page's clock (seconds since ``clock``, the first frame)."""

    def __init__(self, t0: float, t1: float, clock: float | None = None) -> None:
        self.t0, self.t1 = t0, max(t1, t0 + 1e-6)
        self.clock = t0 if clock is None else clock

    def x(self, t: float) -> float:
        return LEFT + (t - self.t0) / (self.t1 - self.t0) * (WIDTH - LEFT - RIGHT)

    def ticks(self, y: float, height: float) -> str:
        span = self.t1 - self.t0
        step = next((s for s in (0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 30, 60, 120, 300, 600, 1800, 3600)
                     if span / s <= 12), 7200)
        out = []
        k = math.ceil((self.t0 - self.clock) / step - 1e-9)
        while self.clock + k * step <= self.t1 + 1e-9:
            t = self.clock + k * step
            x = self.x(t)
            out.append(f'<line x1="{x:.1f}" y1="{y - height:.1f}" x2="{x:.1f}" y2="{y:.1f}" class="grid"/>'
                       f'<text x="{x:.1f}" y="{y + 14:.1f}" class="tick" text-anchor="middle">{round(k * step, 6):g}'
                       "</text>")
            k += 1
        return "".join(out)


def _seekable(axis: _Axis, height: float, label: str) -> str:
    """The opening tag of a chart on ``axis``: the page's script seeks the video on a click, moves the playhead."""
    return (f'<svg viewBox="0 0 {WIDTH} {height:.0f}" class="chart seek" role="img" aria-label="{esc(label)}" '
            f'data-t0="{axis.t0:.6f}" data-t1="{axis.t1:.6f}" data-x0="{LEFT}" data-x1="{WIDTH - RIGHT}">')


def _playhead(y0: float, y1: float) -> str:
    return (f'<line class="playhead" x1="{LEFT}" y1="{y0:.1f}" x2="{LEFT}" y2="{y1:.1f}" '
            'visibility="hidden"/>')


def _label(x: float, y: float, text: str, cls: str = "label") -> str:
    """A right-aligned label left of a chart, on two lines when it is longer than the margin fits."""
    if len(text) <= LABEL_CHARS:
        return f'<text x="{x:.1f}" y="{y:.1f}" class="{cls}" text-anchor="end">{esc(text)}</text>'
    cuts = [i for i, c in enumerate(text) if c in "_ :./-"] or [len(text) // 2]
    cut = min(cuts, key=lambda i: abs(i - len(text) / 2)) + 1
    first, second = text[:cut], text[cut:]
    if len(second) > LABEL_CHARS:
        second = second[:LABEL_CHARS - 1] + "…"
    return (f'<text x="{x:.1f}" y="{y - 7:.1f}" class="{cls}" text-anchor="end"><title>{esc(text)}</title>'
            f'<tspan x="{x:.1f}">{esc(first[:LABEL_CHARS])}</tspan><tspan x="{x:.1f}" dy="15">{esc(second)}</tspan>'
            "</text>")


def _time_range(report: Report, trial: Trial | None) -> tuple[float, float]:
    if trial is not None and trial.n_frames:
        return float(trial.frame_times[0]), float(trial.frame_times[-1])
    times = [a.start for a in report.actions] + [a.end for a in report.actions]
    if report.scores is not None and report.scores.times:
        times += [report.scores.times[0], report.scores.times[-1]]
    return (min(times), max(times)) if times else (0.0, 1.0)


def action_colours(report: Report) -> dict[str, str]:
    colours: dict[str, str] = {}
    for action in report.actions:
        if action.name not in colours:
            colours[action.name] = PALETTE[len(colours) % len(PALETTE)]
    return colours


# -- timeline -----------------------------------------------------------------------------------
def timeline_svg(report: Report, trial: Trial | None, axis: _Axis) -> str:
    """Action bands (failed actions outlined in red, onset as a red line), ground truth and human actions."""
    colours = action_colours(report)
    rows: list[str] = []
    n_onsets = sum(1 for a in report.actions if a.verdict != NOMINAL and _finite(a.onset))
    y, band = 24 + 16 * max(n_onsets - 1, 0), 34
    label_row = 0
    parts = [f'<text x="{LEFT - 8}" y="{y + band / 2 + 5}" class="label" text-anchor="end">robot actions</text>']
    for a in report.actions:
        x0, x1 = axis.x(a.start), axis.x(a.end)
        if trial is not None and trial.n_frames > a.end_frame + 1:  # a band runs to the next frame
            x1 = axis.x(float(trial.frame_times[a.end_frame + 1]))
        width = max(x1 - x0, 1.5)
        failed = a.verdict != NOMINAL
        stroke = f' stroke="{FAIL}" stroke-width="3"' if failed else ' stroke="#ffffff" stroke-width="1"'
        title = f"{a.name}: {a.start - axis.t0:.2f}-{a.end - axis.t0:.2f} s, {a.verdict}"
        parts.append(f'<rect x="{x0:.1f}" y="{y}" width="{width:.1f}" height="{band}" fill="{colours[a.name]}"'
                     f'{stroke}><title>{esc(title)}</title></rect>')
        if width > 9 * len(a.name) * 0.6:
            parts.append(f'<text x="{x0 + width / 2:.1f}" y="{y + band / 2 + 5}" class="band" '
                         f'text-anchor="middle">{esc(a.name)}</text>')
        if failed and _finite(a.onset):
            xo = axis.x(a.onset)  # type: ignore[arg-type]
            ly = y - 10 - 16 * label_row  # one row per onset label, so close onsets stay readable
            label_row += 1
            anchor, lx = ("end", xo - 4) if xo > WIDTH - 260 else ("start", xo + 4)
            parts.append(f'<line x1="{xo:.1f}" y1="{ly + 2}" x2="{xo:.1f}" y2="{y + band + 8}" stroke="{FAIL}" '
                         f'stroke-width="3"/><text x="{lx:.1f}" y="{ly}" class="onset" text-anchor="{anchor}">'
                         f'{esc(a.verdict)} at t = {a.onset - axis.t0:.2f} s</text>')
    rows.append("".join(parts))
    y += band + 14
    gt = report.ground_truth
    if gt is not None and gt.anomalies and trial is not None and trial.n_frames:
        parts = [f'<text x="{LEFT - 8}" y="{y + 15}" class="label" text-anchor="end">labelled anomaly</text>']
        for s, e in gt.anomalies:
            s, e = max(0, s), min(trial.n_frames - 1, e)
            x0, x1 = axis.x(float(trial.frame_times[s])), axis.x(float(trial.frame_times[e]))
            parts.append(f'<rect x="{x0:.1f}" y="{y + 4}" width="{max(x1 - x0, 2):.1f}" height="16" fill="#6d597a">'
                         f'<title>frames {s}-{e}</title></rect>')
        rows.append("".join(parts))
        y += 28
    for label, segments in (("human (recorded)", report.human_actions),
                            ("human (predicted)", report.predicted_human_actions)):
        if not segments:
            continue
        parts = [f'<text x="{LEFT - 8}" y="{y + 15}" class="label" text-anchor="end">{label}</text>']
        for seg in segments:
            x0, x1 = axis.x(seg.start), axis.x(seg.end)
            tip = seg.label if seg.confidence is None else f"{seg.label} ({seg.confidence:.0%})"
            parts.append(f'<rect x="{x0:.1f}" y="{y + 4}" width="{max(x1 - x0, 1.5):.1f}" height="16" '
                         f'fill="#e5e5e5" stroke="#999"><title>{esc(tip)}</title></rect>')
            if x1 - x0 > 7 * len(seg.label):
                parts.append(f'<text x="{(x0 + x1) / 2:.1f}" y="{y + 16}" class="small" text-anchor="middle">'
                             f'{esc(seg.label)}</text>')
        rows.append("".join(parts))
        y += 28
    height = y + 38
    return (_seekable(axis, height, "action timeline") + "".join(rows) + axis.ticks(y + 2, y - 10)
            + _playhead(4, y + 2) +
            f'<text x="{WIDTH - RIGHT}" y="{height - 4}" class="tick" text-anchor="end">time since trial start (s)'
            '</text></svg>')


# -- score curves -------------------------------------------------------------------------------
def _polyline(times: Sequence[float], values: Sequence[float | None], axis: _Axis, y_of) -> list[str]:
    """SVG points strings, split where values are missing."""
    lines, current = [], []
    for t, v in zip(times, values):
        if v is None or not math.isfinite(v):
            if len(current) > 1:
                lines.append(" ".join(current))
            current = []
            continue
        current.append(f"{axis.x(t):.1f},{y_of(v):.1f}")
    if len(current) > 1:
        lines.append(" ".join(current))
    elif len(current) == 1:
        lines.append(current[0] + " " + current[0])
    return lines


def _raw_thresholds(report: Report, detector: str) -> str:
    """The detector's raw-score threshold(s) in words: one value, or a range when it differs per action."""
    values = sorted({round(d.threshold, 4) for a in report.actions for d in a.detectors
                     if d.detector == detector and _finite(d.threshold)})
    if not values:
        return ""
    if len(values) == 1:
        return f"raw threshold {values[0]:.3g}"
    return f"raw thresholds {values[0]:.3g}–{values[-1]:.3g}"


MAX_POINTS = 2000  # per curve: about two points per pixel of the chart


def decimate(times: Sequence[float], values: Sequence[float | None],
             max_points: int = MAX_POINTS) -> tuple[list[float], list[float | None]]:
    """At most ``max_points`` samples, keeping each bin's maximum so that no alarm disappears from the plot."""
    n = len(times)
    if n <= max_points:
        return list(times), list(values)
    edges = np.linspace(0, n, max_points + 1).astype(int)
    data = np.array([np.nan if v is None else v for v in values], dtype=np.float64)
    t = np.asarray(times, dtype=np.float64)
    out_t, out_v = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        if b <= a:
            continue
        chunk = data[a:b]
        out_t.append(float(t[a]))
        out_v.append(float(np.nanmax(chunk)) if np.isfinite(chunk).any() else None)
    return out_t, out_v


def scores_svg(report: Report, axis: _Axis) -> str:
    """One panel per detector plus the fused score, on the normalised scale (threshold = 1)."""
    timeline = report.scores
    if timeline is None or not timeline.times:
        return "<p class='muted'>No score timeline in this report.</p>"
    series = [("fused", *decimate(timeline.times, timeline.fused), "#222222")]
    for i, (name, values) in enumerate(timeline.detectors.items()):
        series.append((name, *decimate(timeline.times, values), DETECTOR_COLOURS[i % len(DETECTOR_COLOURS)]))
    panel, gap, top = 90, 18, 10
    parts = []
    for k, (name, times, values, colour) in enumerate(series):
        finite = [v for v in values if v is not None and math.isfinite(v)]
        peak = max(finite) if finite else 0.0
        y_max = max(2.0, min(math.ceil(peak * 1.1 * 2) / 2, 10.0))
        y0 = top + k * (panel + gap)

        def y_of(v: float, y0: float = y0, y_max: float = y_max) -> float:
            return y0 + panel - min(max(v, 0.0), y_max) / y_max * panel

        parts.append(f'<rect x="{LEFT}" y="{y0}" width="{WIDTH - LEFT - RIGHT}" height="{panel}" class="panel"/>')
        for a in report.actions:
            xa = axis.x(a.start)
            parts.append(f'<line x1="{xa:.1f}" y1="{y0}" x2="{xa:.1f}" y2="{y0 + panel}" class="boundary"/>')
            if a.verdict != NOMINAL and _finite(a.onset):
                xo = axis.x(a.onset)  # type: ignore[arg-type]
                parts.append(f'<line x1="{xo:.1f}" y1="{y0}" x2="{xo:.1f}" y2="{y0 + panel}" stroke="{FAIL}" '
                             'stroke-dasharray="2 3"/>')
        yt = y_of(1.0)
        parts.append(f'<line x1="{LEFT}" y1="{yt:.1f}" x2="{WIDTH - RIGHT}" y2="{yt:.1f}" class="threshold"/>'
                     f'<text x="{WIDTH - RIGHT - 4}" y="{yt - 5:.1f}" class="thr" text-anchor="end">threshold</text>')
        for points in _polyline(times, values, axis, y_of):
            parts.append(f'<polyline points="{points}" fill="none" stroke="{colour}" stroke-width="1.8"/>')
        label = "fused score" if name == "fused" else name
        raw = _raw_thresholds(report, name)
        low = y0 + panel / 2 + (8 if len(label) > LABEL_CHARS else 0)  # below a label on two lines
        parts.append(_label(LEFT - 8, y0 + panel / 2, label)
                     + f'<text x="{LEFT - 8}" y="{low + 15}" class="small" text-anchor="end">'
                     f'peak {peak:.2f}</text>'
                     + (f'<text x="{LEFT - 8}" y="{low + 28}" class="small" text-anchor="end">'
                        f'{esc(raw)}</text>' if raw else "")
                     + f'<text x="{LEFT + 3}" y="{y0 + 11}" class="small">{y_max:g}</text>'
                     f'<text x="{LEFT + 3}" y="{y0 + panel - 3}" class="small">0</text>')
    height = top + len(series) * (panel + gap) + 10
    parts.append(axis.ticks(height - 14, height - 14 - top))
    parts.append(f'<text x="{WIDTH - RIGHT}" y="{height + 16}" class="tick" text-anchor="end">'
                 "time since trial start (s)</text>")
    parts.append(_playhead(top, height - 14))
    return _seekable(axis, height + 22, "score curves") + "".join(parts) + "</svg>"


# -- evidence in physical units ---------------------------------------------------------------
MAX_EVIDENCE_PLOTS = 4  # per failure


def _window(trace: SignalTrace, start: float, end: float) -> list[int]:
    return [i for i, t in enumerate(trace.times) if start - 1e-9 <= t <= end + 1e-9]


def _outside(trace: SignalTrace, i: int) -> bool:
    """The sample lies on the wrong side of its bound (bound traces) or out of its nominal band (band traces)."""
    v = trace.values[i]
    if v is None:
        return False
    lo = trace.lower[i] if i < len(trace.lower) else None
    hi = trace.upper[i] if i < len(trace.upper) else None
    if trace.kind == "band":
        if trace.name.startswith("missing"):
            return lo is not None and v < lo
        return hi is not None and v > hi
    return (lo is not None and v < lo - 1e-12) or (hi is not None and v > hi + 1e-12)


def _deviation(trace: SignalTrace, indices: Sequence[int]) -> float:
    """How far a band trace gets out of its band in these samples, in spreads (0 when it stays inside)."""
    worst = 0.0
    for i in indices:
        v, m = trace.values[i], trace.mean[i] if i < len(trace.mean) else None
        hi = trace.upper[i] if i < len(trace.upper) else None
        if v is None or m is None or hi is None:
            continue
        spread = max(hi - m, 1e-9)
        worst = max(worst, (m - v) / spread if trace.name.startswith("missing") else (v - m) / spread)
    return worst


def violating(trace: SignalTrace, indices: Sequence[int]) -> list[int]:
    """The samples that break the check: every one out of bounds for 'always' (and bands); the last one for
    'at_end'; for 'eventually' all of them when none came within bounds, else none."""
    bad = [i for i in indices if _outside(trace, i)]
    if trace.when == "at_end":
        last = [i for i in indices if trace.values[i] is not None][-1:]
        return [i for i in last if i in bad]
    if trace.when == "eventually":
        valid = [i for i in indices if trace.values[i] is not None]
        return valid if valid and len(bad) == len(valid) else []
    return bad


def evidence_traces(report: Report, start: float, end: float) -> list[SignalTrace]:
    """The traces that explain a failure between ``start`` and ``end``: every bound violated in the window,
    then per detector the band trace that deviates most (when it leaves its band)."""
    chosen: list[SignalTrace] = []
    best_band: dict[str, tuple[float, SignalTrace]] = {}
    for trace in report.traces:
        indices = _window(trace, start, end)
        if not indices:
            continue
        if trace.kind == "bound":
            if violating(trace, indices):
                chosen.append(trace)
        else:
            z = _deviation(trace, indices)
            if z > 1.0 and z > best_band.get(trace.detector, (0.0, trace))[0]:
                best_band[trace.detector] = (z, trace)
    chosen += [trace for _, trace in best_band.values()]
    return chosen[:MAX_EVIDENCE_PLOTS]


def _bound_words(trace: SignalTrace, indices: Sequence[int]) -> str:
    unit = f" {trace.unit}" if trace.unit else ""
    if trace.kind == "band":
        return "grey band: nominal mean ± spread at this point of the action, learned from nominal trials"
    when = {"eventually": " at least once", "at_end": " at the end of the action"}.get(trace.when or "", "")
    return _limits(trace, indices, unit) + when


def _limits(trace: SignalTrace, indices: Sequence[int], unit: str) -> str:
    lows = {round(trace.lower[i], 6) for i in indices if i < len(trace.lower) and trace.lower[i] is not None}
    highs = {round(trace.upper[i], 6) for i in indices if i < len(trace.upper) and trace.upper[i] is not None}
    low = f"{min(lows):.3g}{unit}" if lows else None
    high = f"{max(highs):.3g}{unit}" if highs else None
    if low and high:
        return f"expected between {low} and {high}"
    return f"expected above {low}" if low else f"expected below {high}" if high else ""


def trace_svg(trace: SignalTrace, axis: _Axis, onset: float | None) -> str:
    """The signal in its unit over the window, its bound (dashed) or band (grey), violating samples in red."""
    indices = _window(trace, axis.t0, axis.t1)
    height, top, panel = 170, 12, 120
    values = [trace.values[i] for i in indices]
    bounds = [b for i in indices for b in (trace.lower[i] if i < len(trace.lower) else None,
                                           trace.upper[i] if i < len(trace.upper) else None) if b is not None]
    finite = [v for v in values if v is not None] + bounds
    lo, hi = (min(finite), max(finite)) if finite else (0.0, 1.0)
    pad = max((hi - lo) * 0.08, 1e-6 if hi != lo else max(abs(hi) * 0.1, 0.5))
    lo, hi = lo - pad, hi + pad

    def y_of(v: float) -> float:
        return top + panel - (v - lo) / (hi - lo) * panel

    times = [trace.times[i] for i in indices]
    parts = [f'<rect x="{LEFT}" y="{top}" width="{WIDTH - LEFT - RIGHT}" height="{panel}" class="panel"/>']
    if trace.kind == "band":
        upper = [(t, trace.upper[i]) for t, i in zip(times, indices) if trace.upper[i] is not None]
        lower = [(t, trace.lower[i]) for t, i in zip(times, indices) if trace.lower[i] is not None]
        if len(upper) > 1 and len(lower) > 1:
            points = [f"{axis.x(t):.1f},{y_of(v):.1f}" for t, v in upper]  # type: ignore[arg-type]
            points += [f"{axis.x(t):.1f},{y_of(v):.1f}" for t, v in reversed(lower)]  # type: ignore[arg-type]
            parts.append(f'<polygon points="{" ".join(points)}" class="band"/>')
        means = [trace.mean[i] if i < len(trace.mean) else None for i in indices]
        for points in _polyline(times, means, axis, y_of):
            parts.append(f'<polyline points="{points}" fill="none" class="nominal"/>')
    else:
        for side in (trace.lower, trace.upper):
            for points in _polyline(times, [side[i] if i < len(side) else None for i in indices], axis, y_of):
                parts.append(f'<polyline points="{points}" fill="none" class="threshold"/>')
    for points in _polyline(times, values, axis, y_of):
        parts.append(f'<polyline points="{points}" fill="none" stroke="#1f3b73" stroke-width="2"/>')
    bad = violating(trace, indices)
    for i in bad:
        parts.append(f'<circle cx="{axis.x(trace.times[i]):.1f}" cy="{y_of(trace.values[i]):.1f}" r="2.6" '  # type: ignore[arg-type]
                     f'class="violation"/>')
    if bad:
        first = trace.times[bad[0]]
        words = {"at_end": "out at the end", "eventually": "never within bounds"}.get(trace.when or "", "first out")
        x = axis.x(first)
        anchor, x = ("end", x - 4) if x > WIDTH - 260 else ("start", x + 4)
        parts.append(f'<text x="{x:.1f}" y="{top + panel - 6}" class="onset" text-anchor="{anchor}">{words} at '
                     f't = {first - axis.clock:.2f} s</text>')
    if onset is not None and _finite(onset):
        xo = axis.x(onset)
        parts.append(f'<line x1="{xo:.1f}" y1="{top}" x2="{xo:.1f}" y2="{top + panel}" stroke="{FAIL}" '
                     'stroke-dasharray="2 3"/>')
    parts.append(_label(LEFT - 8, top + panel / 2, trace.label)
                 + f'<text x="{LEFT - 8}" y="{top + panel / 2 + 24}" class="small" text-anchor="end">'
                 f'{esc(trace.unit or "no unit")}</text>'
                 f'<text x="{LEFT - 4}" y="{top + 9}" class="small" text-anchor="end">{hi:.3g}</text>'
                 f'<text x="{LEFT - 4}" y="{top + panel}" class="small" text-anchor="end">{lo:.3g}</text>')
    parts.append(axis.ticks(top + panel, panel) + _playhead(top, top + panel))
    parts.append(f'<text x="{WIDTH - RIGHT}" y="{height - 6}" class="tick" text-anchor="end">t (s since trial '
                 "start)</text>")
    return _seekable(axis, height, f"{trace.label} against its bound") + "".join(parts) + "</svg>"


def evidence_plots_html(report: Report, start: float, end: float, onset: float | None, clock: float) -> str:
    traces = evidence_traces(report, start, end)
    if not traces:
        return ""
    span = max(end - start, 1e-3)
    axis = _Axis(start - 0.05 * span, end + 0.05 * span, clock=clock)
    blocks = []
    for trace in traces:
        indices = _window(trace, axis.t0, axis.t1)
        what = ("object expectation" if trace.objects else "expectation" if trace.kind == "bound"
                else "region check")
        blocks.append(f"<figure class='trace'><figcaption><b>{esc(trace.label)}</b>"
                      f"{' in ' + esc(trace.unit) if trace.unit else ''} · {what} <code>{esc(trace.name)}</code> "
                      f"({esc(trace.detector)}) · {esc(_bound_words(trace, indices))}; red dots: where the check fails"
                      f"</figcaption>{trace_svg(trace, axis, onset)}</figure>")
    return "<h4>The signals against their bounds</h4>" + "".join(blocks)


# -- key frames ---------------------------------------------------------------------------------
AROUND_ONSET_S = 0.5  # key frames this long before and after an onset


def _frame_period(a: ActionReport) -> float:
    frames = a.end_frame - a.start_frame
    return (a.end - a.start) / frames if frames > 0 and a.end > a.start else 0.0


def key_frame_list(report: Report) -> list[tuple[int, str, bool]]:
    """(frame, caption, is_onset): each onset and the frames around it first, then the action boundaries;
    at most MAX_KEY_FRAMES."""
    chosen: dict[int, tuple[str, bool]] = {}
    for a in report.actions:
        if a.verdict != NOMINAL and a.onset_frame is not None:
            chosen.setdefault(a.onset_frame, (f"onset of {a.verdict} in '{a.name}'", True))
    for a in report.actions:
        if a.verdict == NOMINAL or a.onset_frame is None:
            continue
        period = _frame_period(a)
        step = max(int(round(AROUND_ONSET_S / period)), 1) if period > 0 else 3
        for frame, what in ((a.onset_frame - step, "before"), (a.onset_frame + step, "after")):
            if a.start_frame <= frame <= a.end_frame:
                chosen.setdefault(frame, (f"{step * period:.2f} s {what} the onset of {a.verdict}"
                                          if period > 0 else f"{what} the onset of {a.verdict}", False))
    for a in sorted(report.actions, key=lambda a: a.verdict == NOMINAL):
        for frame, what in ((a.start_frame, "start"), (a.end_frame, "end")):
            chosen.setdefault(frame, (f"{what} of '{a.name}'", False))
        for frame in a.key_frames:
            chosen.setdefault(frame, (f"in '{a.name}'", False))
        if len(chosen) >= MAX_KEY_FRAMES:
            break
    items = [(f, c, o) for f, (c, o) in chosen.items()][:MAX_KEY_FRAMES]
    return sorted(items)


ObjectSpans = list[tuple[float, float, frozenset[str]]]


def object_check_spans(report: Report) -> ObjectSpans:
    """(start, end, object expectations) per failure: the span of the failed action and its consequences,
    and the object expectations (trace names) in its evidence; failures without one are left out."""
    if not any(tr.objects for tr in report.traces):
        return []
    spans = []
    for failure, consequences in stories(report):
        end = max([failure.end] + [c.end for c in consequences])
        names = frozenset(tr.name for tr in evidence_traces(report, failure.start, end) if tr.objects)
        if names:
            spans.append((failure.start, end, names))
    return spans


def violated_object_checks(report: Report, time: float, spans: ObjectSpans | None = None) -> set[str]:
    """The object expectations in the evidence of a failure whose span holds ``time``."""
    spans = object_check_spans(report) if spans is None else spans
    return {n for start, end, names in spans if start - 1e-9 <= time <= end + 1e-9 for n in names}


OBJECT_RED, TARGET_AMBER = (230, 40, 40), (255, 190, 30)  # RGB


def draw_object_boxes(report: Report, frame: int, image: np.ndarray, violated: set[str], thick: int,
                      bgr: bool = False, source_size: Sequence[int] | None = None) -> None:
    """Outline, in place, the boxes read on ``frame`` by the ``violated`` object expectations: the object
    they name in red, the container, region or object it is compared with in amber, each labelled.
    ``image`` is the frame at any size: the boxes are scaled from their trace's image size, else from
    ``source_size`` (the trial's frames, when ``image`` is a resized one), else taken as ``image``'s pixels."""
    import cv2

    if not violated:
        return
    h, w = image.shape[:2]
    drawn: set[str] = set()
    for trace, named in object_boxes(report, frame):
        if trace.name not in violated:
            continue
        size = trace.image_size or source_size or [w, h]
        sx, sy = w / float(size[0]), h / float(size[1])
        for i, (name, box) in enumerate(named.items()):
            if name in drawn:
                continue
            drawn.add(name)
            colour = OBJECT_RED if i == 0 else TARGET_AMBER
            colour = colour[::-1] if bgr else colour
            p0 = (int(box[0] * sx), int(box[1] * sy))
            p1 = (int(box[2] * sx) - 1, int(box[3] * sy) - 1)
            cv2.rectangle(image, p0, p1, colour, 2 * thick if i == 0 else thick)
            scale = 0.3 * thick + 0.1
            (tw, th), _ = cv2.getTextSize(name, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
            above, below = p0[1] - 3, p1[1] + th + 4  # the object's name below its box, the other's above
            y = (below if below < h else above) if i == 0 else (above if above > th else min(below, h - 2))
            x = int(np.clip(p0[0], 0, max(w - tw - 1, 0)))  # the whole name inside the image
            cv2.putText(image, name, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


def _with_regions(report: Report, frame: int, image: np.ndarray, time: float,
                  spans: ObjectSpans | None = None) -> np.ndarray:
    """The frame with the regions measured on it outlined (the deviating one thick red) and the boxes of the
    violated object expectations (see :func:`draw_object_boxes`), as RGB."""
    boxes = region_boxes(report, frame)
    objects = [tr for tr, _ in object_boxes(report, frame)]
    if not boxes and not objects:
        return image
    import cv2

    image = np.ascontiguousarray(np.asarray(image, dtype=np.uint8).copy())
    if image.ndim == 2:
        image = np.stack([image] * 3, axis=-1)
    h, w = image.shape[:2]
    thick = max(1, w // 160)
    if objects:
        draw_object_boxes(report, frame, image, violated_object_checks(report, time, spans), thick)
    if not boxes:
        return image
    deviating = deviating_region(report, frame, time)
    for trace, box in boxes:
        size = trace.image_size or [w, h]
        whole = box[0] <= 0 and box[1] <= 0 and box[2] >= size[0] and box[3] >= size[1]
        if trace.name != deviating and (whole or trace.name.startswith("missing")):
            continue
        sx, sy = w / float(size[0]), h / float(size[1])
        p0 = (int(box[0] * sx), int(box[1] * sy))
        p1 = (int(box[2] * sx) - 1, int(box[3] * sy) - 1)
        red = trace.name == deviating
        cv2.rectangle(image, p0, p1, (230, 40, 40) if red else (235, 235, 235), 2 * thick if red else thick)
        cv2.putText(image, trace.name.split(":", 1)[-1], (p0[0] + 3, p0[1] + 6 + 6 * thick),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.3 * thick + 0.1, (230, 40, 40) if red else (235, 235, 235), 1,
                    cv2.LINE_AA)
    return image


def jpeg_data_uri(frame: np.ndarray, width: int = THUMB_WIDTH, quality: int = 80) -> str:
    import cv2

    image = np.asarray(frame)
    if image.dtype != np.uint8:
        image = np.clip(image, 0, 255).astype(np.uint8)
    if image.ndim == 2:
        image = np.stack([image] * 3, axis=-1)
    h, w = image.shape[:2]
    if w > width:
        image = cv2.resize(image, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("cannot encode a key frame as JPEG")
    return "data:image/jpeg;base64," + base64.b64encode(data.tobytes()).decode("ascii")


def key_frames_html(report: Report, trial: Trial | None, t0: float) -> str:
    if trial is None or trial.frames is None:
        return "<p class='muted'>This trial has no video: no key frames.</p>"
    cells = []
    spans = object_check_spans(report)
    for frame, caption, onset in key_frame_list(report):
        if not 0 <= frame < len(trial.frames):
            continue
        t = float(trial.frame_times[frame]) if frame < trial.n_frames else float("nan")
        try:
            uri = jpeg_data_uri(_with_regions(report, frame, trial.frames[frame], t, spans))
        except Exception as exc:  # noqa: BLE001 - a bad frame must not lose the whole report
            cells.append(f"<figure><figcaption>frame {frame}: cannot decode ({esc(exc)})</figcaption></figure>")
            continue
        cls = ' class="onset"' if onset else ""
        cells.append(f'<figure{cls} data-t="{t:.6f}"><img src="{uri}" alt="frame {frame}"/>'
                     f"<figcaption>{esc(caption)}<br/>frame {frame}, t = {t - t0:.2f} s</figcaption></figure>")
    return '<div class="frames">' + "".join(cells) + "</div>" if cells else "<p class='muted'>No key frames.</p>"


# -- the story of each failure ------------------------------------------------------------------
def _verdict_badge(verdict: str) -> str:
    colour = OK if verdict == NOMINAL else "#8a8a8a" if verdict in (UNMONITORED, "not monitored") else FAIL
    return f'<span class="badge" style="background:{colour}">{esc(verdict)}</span>'


def _seconds(t: float | None, t0: float) -> str:
    return "–" if not _finite(t) else f"{t - t0:.2f} s"  # type: ignore[operator]


def _at(t: float | None, t0: float) -> str:
    """A moment on the page's one clock: ``t = 3.80 s`` (seconds since the trial's first frame)."""
    return "–" if not _finite(t) else f"t = {t - t0:.2f} s"  # type: ignore[operator]


def _confidence(value: float, calibrated: bool) -> str:
    how = "calibrated probability" if calibrated else "uncalibrated score"
    return f"confidence {value:.0%} <span class='muted'>({how})</span>"


def _is_consequence(later: ActionReport, failure: ActionReport, failures: Sequence[ActionReport],
                    actions: Sequence[ActionReport]) -> bool:
    """``later`` is folded into ``failure``: it says so (consequence_of), it is an unnamed alarm after it, or
    the same failure mode lasting into the next actions."""
    if later is failure or later.start < failure.start:
        return False
    if later.consequence_of:
        return later.consequence_of == f"{failure.verdict} in {failure.name}"
    before = [f for f in failures if f.start <= later.start and f.verdict != UNKNOWN_FAILURE and f is not later
              and not f.consequence_of]
    if later.verdict == UNKNOWN_FAILURE:
        return bool(before) and before[-1] is failure
    # the same failure mode again in the actions right after (no nominal one between): one lasting failure
    if later.verdict != failure.verdict:
        return False
    between = [a for a in actions if failure.start < a.start < later.start]
    return all(a.verdict not in (NOMINAL, UNMONITORED) for a in between)


def stories(report: Report) -> list[tuple[ActionReport, list[ActionReport]]]:
    """(failure, its consequences) per failure an operator must act on, in time order."""
    failures = [a for a in report.actions if a.verdict not in (NOMINAL, UNMONITORED)]
    out = []
    folded: set[int] = set()
    for failure in failures:
        if id(failure) in folded:
            continue
        consequences = [a for a in failures if _is_consequence(a, failure, failures, report.actions)]
        folded.update(id(a) for a in consequences)
        out.append((failure, consequences))
    return [(f, c) for f, c in out if id(f) not in folded]


def _short_sentences(evidence: Sequence[str], limit: int = 3) -> list[str]:
    first = _first_per_source(evidence)
    out = [e + (f" <span class='muted'>(and {n - 1} more frames)</span>" if n > 1 else "")
           for e, n in ((esc(e), n) for e, n in first[:limit])]
    if len(first) > limit:
        out.append(f"<span class='muted'>{len(first) - limit} more in the actions table</span>")
    return out


def _evidence_by_detector(a: ActionReport, t0: float) -> str:
    items = []
    for d in a.detectors:
        if not (d.fired or d.degraded):
            continue
        state = "isolated" if d.degraded else f"alarm from {_at(d.first_alarm, t0)}" if d.first_alarm is not None \
            else "alarm"
        peak = f", peak {d.max_score:.2f}× its threshold" if _finite(d.max_score) and not d.degraded else ""
        points = "".join(f"<li>{s}</li>" for s in _short_sentences(d.evidence))
        items.append(f"<li><b>{esc(d.detector)}</b> <span class='muted'>({esc(d.type)}: {state}{peak})</span>"
                     f"{'<ul>' + points + '</ul>' if points else ''}</li>")
    return "<ul class='evidence'>" + "".join(items) + "</ul>" if items else ""


_IDENTIFIED = {"symbolic": "ranked over the task model", "learned": "a classifier fitted on labelled failures",
               "detector": "a detector's own verdict"}


def story_html(report: Report, failure: ActionReport, consequences: Sequence[ActionReport], t0: float) -> str:
    mode = failure.verdict.replace("_", " ")
    headline = (f"{esc(mode)} during “{esc(failure.name)}” at {_at(failure.onset, t0)}")
    recovery = (f'<p class="recovery"><b>What to do:</b> {esc(failure.recovery)}</p>' if failure.recovery else "")
    who = f" · identified by {esc(_IDENTIFIED.get(failure.identified_by or '', failure.identified_by))}" \
        if failure.identified_by else ""
    calibrated = report.confidence_calibrated
    override = ""
    if failure.symbolic_verdict and failure.symbolic_verdict != failure.verdict:
        override = (f"<p class='meta override'>The learned identifier overrode the task model's ranking, which "
                    f"named <b>{esc(failure.symbolic_verdict.replace('_', ' '))}</b>.</p>")
    parts = [f'<div class="verdict fail story" data-t="{failure.onset if _finite(failure.onset) else failure.start}">'
             f"<h3>{headline}</h3>"
             f"<p class='meta'>{_confidence(failure.confidence, calibrated)}{who} · action ran "
             f"{_at(failure.start, t0)} to {_at(failure.end, t0)}</p>{override}{recovery}"]
    evidence = _evidence_by_detector(failure, t0)
    if evidence:
        parts.append(f"<h4>Evidence</h4>{evidence}")
    end = max([failure.end] + [c.end for c in consequences])
    parts.append(evidence_plots_html(report, failure.start, end, failure.onset, t0))
    runners = failure.candidates[1:4]
    if runners:
        rows = "".join(f"<li><b>{esc(c.name)}</b> <span class='muted'>(score {c.score:.1f})</span>: why not: "
                       f"{esc(c.reason)}</li>" for c in runners)
        first = failure.candidates[0]
        named = (f"<p class='small-p'>Named: <b>{esc(first.name)}</b> ({esc(first.reason)})</p>"
                 if first.name == failure.verdict else "")
        parts.append(f"<h4>Other failure modes weighed</h4>{named}<ul>{rows}</ul>")
    if consequences:
        rows = "".join(f"<li>“{esc(c.name)}” alarmed too ({esc(c.verdict)} at {_at(c.onset, t0)}; seen by "
                       f"{esc(', '.join(c.contributing) or 'none')}): a consequence of this failure, not a new one"
                       "</li>" for c in consequences)
        parts.append(f"<h4>What followed</h4><ul>{rows}</ul>")
    parts.append("</div>")
    return "".join(parts)


def checked_html(report: Report, t0: float) -> str:
    """For a nominal report: what was checked, so that 'nothing found' reads as a result."""
    lines = [f"{len(report.actions)} actions ran, from {_at(report.actions[0].start, t0)} to "
             f"{_at(report.actions[-1].end, t0)}."] if report.actions else []
    detectors: dict[str, tuple[str, float]] = {}
    for a in report.actions:
        for d in a.detectors:
            peak = d.max_score if _finite(d.max_score) else -math.inf
            if d.detector not in detectors or peak > detectors[d.detector][1]:  # type: ignore[operator]
                detectors[d.detector] = (d.type, peak)  # type: ignore[assignment]
    for name, (kind, peak) in detectors.items():
        note = f"highest score {peak:.2f}× its threshold" if math.isfinite(peak) else "no opinion"
        lines.append(f"<b>{esc(name)}</b> ({esc(kind)}) watched every action: {note}.")
    bounds = [t for t in report.traces if t.kind == "bound"]
    if bounds:
        names = ", ".join(f"{esc(t.name)} ({esc(t.label)}{', ' + esc(t.unit) if t.unit else ''}; in "
                          f"{esc(', '.join(t.actions))})" for t in bounds)
        lines.append(f"Expectations checked against their bounds: {names}; all held.")
    regions = sorted({t.name.split(":", 1)[-1] for t in report.traces if t.kind == "band"})
    if regions:
        lines.append(f"Motion checked against its nominal band in the regions {esc(', '.join(regions))}.")
    h = report.health
    lines.append(f"{h.scored_frames} of {h.frames} frames scored, {h.stale_frames} stale"
                 + (f"; isolated detectors: {esc(', '.join(h.degraded))}" if h.degraded else "") + ".")
    return "<h4>What was checked</h4><ul>" + "".join(f"<li>{line}</li>" for line in lines) + "</ul>"


def explanation_html(report: Report, t0: float) -> str:
    told = stories(report)
    if not told:
        ok = report.verdict == NOMINAL
        return (f'<div class="verdict {"ok" if ok else "muted-box"}"><p class="big">'
                f'{esc(report.summary or "All actions ran as expected.")}</p>{checked_html(report, t0)}</div>')
    return "".join(story_html(report, failure, consequences, t0) for failure, consequences in told)


def _first_per_source(sentences: Sequence[str]) -> list[tuple[str, int]]:
    """The first sentence per source ("expectation 'x'", ...) with how often it repeats, in order."""
    groups: dict[str, list[str]] = {}
    for sentence in sentences:
        for part in sentence.split("; "):
            key = part.split(":", 1)[0] if ":" in part[:80] else part
            groups.setdefault(key, []).append(part)
    return [(items[0], len(items)) for items in groups.values()]


def _evidence_cell(a: ActionReport) -> str:
    items = []
    for d in a.detectors:
        if not (d.fired or d.degraded or d.evidence):
            continue
        state = "degraded" if d.degraded else ("fired" if d.fired else "quiet")
        first = _first_per_source(d.evidence)
        words = "<br/>".join(esc(e) + (f" <span class='muted'>(and {n - 1} more frames)</span>" if n > 1 else "")
                             for e, n in first[:4])
        more = f" (+{len(first) - 4} more)" if len(first) > 4 else ""
        peak = f", peak {d.max_score:.2f}" if _finite(d.max_score) else ""
        items.append(f"<li><b>{esc(d.detector)}</b> <span class='{state}'>{state}</span>{peak}"
                     f"{'<br/>' + words + more if words else ''}</li>")
    return "<ul>" + "".join(items) + "</ul>" if items else "<span class='muted'>all quiet</span>"


def actions_table(report: Report, t0: float) -> str:
    rows = []
    folded = {id(c): f for f, cs in stories(report) for c in cs}
    for a in report.actions:
        predicted = f" <span class='muted'>(predicted, {a.predicted.confidence:.0%})</span>" if a.predicted else ""
        cause = folded.get(id(a))
        note = (f"<br/><span class='muted'>consequence of {esc(cause.verdict)} in “{esc(cause.name)}”</span>"
                if cause is not None else "")
        rows.append(f"<tr class='{'failrow' if a.verdict != NOMINAL else ''}'><td>{esc(a.name)}{predicted}</td>"
                    f"<td class='t'>{_seconds(a.start, t0)}</td><td class='t'>{_seconds(a.end, t0)}</td>"
                    f"<td>{_verdict_badge(a.verdict)}{note}</td><td class='t'>{_seconds(a.onset, t0)}</td>"
                    f"<td>{a.confidence:.0%}</td><td>{_evidence_cell(a)}</td></tr>")
    return ("<table><thead><tr><th>action</th><th>start</th><th>end</th><th>verdict</th><th>onset</th>"
            "<th>confidence</th><th>evidence</th></tr></thead><tbody>" + "".join(rows) + "</tbody></table>")


def health_html(report: Report) -> str:
    h, tm = report.health, report.timings
    items = [f"<li>{h.frames} frames monitored, {h.stale_frames} stale</li>"]
    for name, why in h.degraded.items():
        items.append(f"<li class='degraded'>detector <b>{esc(name)}</b> isolated: {esc(why)}</li>")
    for stream, count in h.nan_readings.items():
        items.append(f"<li>{esc(stream)}: NaN readings in {count} frames</li>")
    items += [f"<li>{esc(w)}</li>" for w in h.warnings]
    timing_rows = "".join(f"<tr><td>{esc(k)}</td><td>{v:.3f}</td></tr>" for k, v in tm.detectors_ms.items())
    timing_rows += "".join(f"<tr><td>feature {esc(k)}</td><td>{v:.3f}</td></tr>" for k, v in tm.features_ms.items())
    if tm.frame_ms is not None:
        timing_rows += f"<tr><td><b>whole frame</b></td><td><b>{tm.frame_ms:.3f}</b></td></tr>"
    timings = (f"<table class='narrow'><thead><tr><th>ms per frame</th><th></th></tr></thead><tbody>{timing_rows}"
               "</tbody></table>") if timing_rows else ""
    return f"<ul>{''.join(items)}</ul>{timings}"


def _truth(report: Report) -> str | None:
    gt = report.ground_truth
    if gt is None or (gt.outcome is None and not gt.anomalies):
        return None
    return gt.outcome_name or (str(gt.outcome) if gt.outcome is not None else "anomalous")


def _ground_truth_line(report: Report) -> str:
    truth = _truth(report)
    if truth is None:
        return ""
    gt = report.ground_truth
    agrees = (truth == report.verdict) if gt is not None and gt.outcome is not None else None
    mark = "" if agrees is None else (" ✔ agrees" if agrees else " ✘ differs")
    return f"<p>Ground truth recorded with the trial: <b>{esc(truth)}</b>{mark}</p>"


CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:24px auto;max-width:1100px;color:#1d1d1d;
 padding:0 16px;line-height:1.4}
h1{margin:0 0 4px 0;font-size:26px}h2{margin-top:32px;border-bottom:1px solid #ddd;padding-bottom:4px;font-size:20px}
h4{margin:12px 0 4px 0;font-size:15px}
.badge{color:#fff;border-radius:4px;padding:2px 8px;font-weight:600;font-size:14px;white-space:nowrap}
.verdict{border-radius:6px;padding:12px 16px;margin:12px 0}.verdict h3{margin:0 0 6px 0;font-size:19px}
.verdict.fail{background:#fdecea;border-left:6px solid #d62828}.verdict.ok{background:#e8f5f2;border-left:6px solid #2a9d8f}
.verdict.muted-box{background:#f1f1f1;border-left:6px solid #8a8a8a}
.big{font-size:16px;margin:4px 0}.recovery{font-size:16px;background:#fff7e0;padding:6px 10px;border-radius:4px}
.muted{color:#666;font-size:13px}.chart{width:100%;height:auto;display:block}.seek{cursor:pointer}
.chart text{font-family:system-ui,sans-serif}.label{font-size:13px;fill:#222}.band{font-size:13px;fill:#111;font-weight:600}
.tick{font-size:11px;fill:#555}.small{font-size:10px;fill:#666}.onset{font-size:12px;fill:#d62828;font-weight:700}
.grid{stroke:#e6e6e6}.panel{fill:#fafafa;stroke:#ddd}.boundary{stroke:#bbb;stroke-dasharray:3 3}
.threshold{stroke:#d62828;stroke-width:1.2;stroke-dasharray:6 4}.thr{font-size:10px;fill:#d62828}
polygon.band{fill:#9db4d6;fill-opacity:.45;stroke:none}.nominal{stroke:#5c7cab;stroke-width:1;stroke-dasharray:4 3}
.violation{fill:#d62828}.playhead{stroke:#111;stroke-width:2}
table{border-collapse:collapse;width:100%;font-size:14px}th,td{border-bottom:1px solid #e5e5e5;padding:6px 8px;
 text-align:left;vertical-align:top}td.t{white-space:nowrap}th{background:#f3f3f3}table.narrow{width:auto}
td ul{margin:0;padding-left:16px}.failrow{background:#fff5f5}.fired{color:#d62828;font-weight:600}
.degraded{color:#9a6700}.quiet{color:#666}.evidence li{margin:2px 0}
.frames{display:flex;flex-wrap:wrap;gap:10px}figure{margin:0;width:320px;font-size:12px}
figure img{width:100%;border:1px solid #ccc;border-radius:3px}figure.onset img{border:3px solid #d62828}
figure.trace{width:100%;margin:6px 0}figure.trace figcaption{font-size:13px}
.frames figure[data-t]{cursor:pointer}
.meta{color:#444;font-size:14px}.legend span{display:inline-block;margin-right:12px;font-size:13px}
.legend i{display:inline-block;width:14px;height:10px;margin-right:4px;vertical-align:middle}
.clock{font-size:13px;color:#444;background:#f3f3f3;padding:4px 8px;border-radius:4px;display:inline-block}
video{width:100%;max-width:640px;border:1px solid #ccc;border-radius:3px;background:#000}
.filters{margin:8px 0}.filters input,.filters select{font-size:14px;padding:3px 6px;margin-right:8px}
th.sortable{cursor:pointer;user-select:none}th.sortable:after{content:" ↕";color:#999}
td[data-v]{white-space:nowrap}table.confusion{width:auto}table.confusion td{text-align:center}table.confusion td.diag{background:#e8f5f2}
"""


def artifact_images_html(report: Report, base_dir: Path | None) -> str:
    """Images detectors wrote for the report (classifier frames and crops), embedded so the page stays whole."""
    figures = []
    for artifact in report.artifacts:
        path = Path(artifact.path)
        if path.suffix.lower() not in (".jpg", ".jpeg", ".png"):
            continue
        if not path.is_absolute() and base_dir is not None:
            path = base_dir / path
        try:
            data = path.read_bytes()
        except OSError:
            continue
        kind = "png" if path.suffix.lower() == ".png" else "jpeg"
        uri = f"data:image/{kind};base64," + base64.b64encode(data).decode("ascii")
        where = f" ({esc(artifact.action)})" if artifact.action else ""
        figures.append(f'<figure style="width:480px"><img src="{uri}" alt="{esc(artifact.kind)}"/>'
                       f"<figcaption>{esc(artifact.caption or artifact.kind)}{where}</figcaption></figure>")
    if not figures:
        return ""
    return "<h2>What the detectors looked at</h2>\n<div class=\"frames\">" + "".join(figures) + "</div>"


# -- the video and the script that syncs it -----------------------------------------------------
MAX_CLOCK_POINTS = 1000


def video_clock(report: Report, trial: Trial | None) -> dict[str, object] | None:
    """How trial time maps to video time: frame i of the annotated video shows at i / fps."""
    if trial is not None and trial.n_frames:
        times = np.asarray(trial.frame_times, dtype=np.float64)
        fps = trial.fps if math.isfinite(trial.fps) and trial.fps > 0 else 30.0
    elif report.scores is not None and report.scores.times and report.scores.frames_per_sample == 1:
        times = np.asarray(report.scores.times, dtype=np.float64)
        span = float(times[-1] - times[0])
        fps = (len(times) - 1) / span if span > 0 else 30.0
    else:
        return None
    step = max(1, int(math.ceil(len(times) / MAX_CLOCK_POINTS)))
    frames = list(range(0, len(times), step))
    if frames[-1] != len(times) - 1:
        frames.append(len(times) - 1)
    return {"fps": round(float(fps), 6), "frames": frames, "times": [round(float(times[i]), 6) for i in frames],
            "n": int(len(times))}


SCRIPT = """
(function(){
  var video=document.getElementById('video');
  var clock=JSON.parse(document.getElementById('clock').textContent||'null');
  function frameOf(t){var ts=clock.times,fs=clock.frames;if(t<=ts[0])return fs[0];
    for(var i=1;i<ts.length;i++){if(t<=ts[i]){var a=ts[i-1],b=ts[i];
      return fs[i-1]+(b>a?(t-a)/(b-a):0)*(fs[i]-fs[i-1]);}}return fs[fs.length-1];}
  function timeOf(v){var f=Math.min(Math.floor(v*clock.fps+1e-6),clock.n-1),ts=clock.times,fs=clock.frames;if(f<=fs[0])return ts[0];
    for(var i=1;i<fs.length;i++){if(f<=fs[i]){var a=fs[i-1],b=fs[i];
      return ts[i-1]+(b>a?(f-a)/(b-a):0)*(ts[i]-ts[i-1]);}}return ts[ts.length-1];}
  var charts=[].slice.call(document.querySelectorAll('svg.seek'));
  function seek(t){if(!video||!clock)return;var v=(Math.round(frameOf(t))+0.5)/clock.fps;
    video.currentTime=Math.min(Math.max(v,0),Math.max((video.duration||v)-1e-3,0));}
  charts.forEach(function(svg){svg.addEventListener('click',function(e){
    var r=svg.getBoundingClientRect(),vb=svg.viewBox.baseVal,x=(e.clientX-r.left)/r.width*vb.width;
    var t0=+svg.dataset.t0,t1=+svg.dataset.t1,x0=+svg.dataset.x0,x1=+svg.dataset.x1;
    if(x<x0||x>x1)return;seek(t0+(x-x0)/(x1-x0)*(t1-t0));});});
  [].slice.call(document.querySelectorAll('[data-t]')).forEach(function(el){
    if(el.tagName.toLowerCase()==='svg')return;
    el.addEventListener('click',function(){seek(+el.dataset.t);});});
  function draw(){if(!video||!clock)return;var t=timeOf(video.currentTime);
    var out=document.getElementById('now');if(out)out.textContent='t = '+(t-clock.origin).toFixed(2)+' s';
    charts.forEach(function(svg){var line=svg.querySelector('.playhead');if(!line)return;
      var t0=+svg.dataset.t0,t1=+svg.dataset.t1,x0=+svg.dataset.x0,x1=+svg.dataset.x1;
      if(t<t0||t>t1){line.setAttribute('visibility','hidden');return;}
      var x=x0+(t-t0)/(t1-t0)*(x1-x0);line.setAttribute('x1',x);line.setAttribute('x2',x);
      line.setAttribute('visibility','visible');});}
  if(video&&clock){video.addEventListener('timeupdate',draw);video.addEventListener('seeked',draw);
    video.addEventListener('loadeddata',draw);
    (function tick(){if(!video.paused)draw();window.requestAnimationFrame(tick);})();}
})();
"""


def video_html(report: Report, trial: Trial | None, t0: float, base_dir: Path | None = None) -> tuple[str, str]:
    """(the video section, the clock JSON) when the report has an annotated video browsers play next to it."""
    video = [a for a in report.artifacts if a.kind == "video"]
    playable = [a for a in video if plays_in_browsers(Path(a.path) if base_dir is None or Path(a.path).is_absolute()
                                                      else base_dir / a.path)]
    clock = video_clock(report, trial)
    links = "".join(f'<p><a href="{esc(a.path)}">{esc(a.caption or "annotated video")}</a></p>'
                    for a in video if a not in playable)
    if not playable or clock is None:
        return links, "null"
    clock["origin"] = round(t0, 6)
    a = playable[0]
    section = (f'<video id="video" controls preload="auto" muted playsinline src="{esc(a.path)}"></video>'
               f"<p class='muted'>{esc(a.caption or 'annotated video')} · <span id='now'>t = 0.00 s</span> · "
               "click the timeline, any chart or a key frame to jump there</p>" + links)
    import json

    return section, json.dumps(clock, separators=(",", ":")).replace("</", "<\\/")


def render_html(report: Report, trial: Trial | None = None, base_dir: Path | None = None,
                page_dir: Path | None = None) -> str:
    """The report as one HTML document (string); ``base_dir`` resolves relative artifact paths, ``page_dir``
    (default ``base_dir``) is where the page will be, beside its video."""
    t0, t1 = _time_range(report, trial)
    axis = _Axis(t0, t1)
    colours = action_colours(report)
    legend = "".join(f'<span><i style="background:{c}"></i>{esc(n)}</span>' for n, c in colours.items())
    onset = f" at {_at(report.onset, t0)}" if report.onset is not None else ""
    where = f" during “{esc(report.failed_action)}”{onset}" if report.failed_action else ""
    video, clock = video_html(report, trial, t0, page_dir or base_dir)
    confidence = _confidence(report.confidence, report.confidence_calibrated)
    body = f"""
<h1>{esc(report.task)} · trial {esc(report.trial)}</h1>
<p class="meta">Verdict {_verdict_badge(report.verdict)}{where} · {confidence} ·
 {len(report.actions)} actions · taskmon {esc(report.taskmon_version)}</p>
<p class="clock">One clock on this page: <b>t</b> = seconds since the trial's first frame
 (t = 0 s is {t0:.3f} s on the recording's clock).</p>
{_ground_truth_line(report)}
<h2>What happened</h2>
{explanation_html(report, t0)}
<h2>Video and action timeline</h2>
{video}
<div class="legend">{legend}</div>
{timeline_svg(report, trial, axis)}
<h2>Key frames</h2>
{key_frames_html(report, trial, t0)}
<h2>Scores per detector</h2>
<p class="muted">Normalised scores: 0 is typical of nominal trials, 1 (dashed red line) is the detector's calibrated
 threshold; an alarm is a score at or above 1. Dotted grey lines are action boundaries, red dotted lines failure onsets.</p>
{scores_svg(report, axis)}
{artifact_images_html(report, base_dir)}
<h2>Actions</h2>
{actions_table(report, t0)}
<h2>Monitor health and timings</h2>
{health_html(report)}
<script type="application/json" id="clock">{clock}</script>
<script>{SCRIPT}</script>
"""
    title = f"taskmon · {report.task} · {report.trial} · {report.verdict}"
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"/><title>{esc(title)}</title>'
            f'<meta name="viewport" content="width=device-width, initial-scale=1"/><style>{CSS}</style></head>'
            f"<body>{body}</body></html>\n")


def write_html(report: Report, trial: Trial | None, out_dir: str | Path, base_dir: str | Path | None = None) -> Path:
    """Write ``out_dir/report.html`` (self-contained but for the video beside it) and return its path.

    ``base_dir``: where the report's relative artifact paths are (default ``out_dir``).
    """
    out = Path(out_dir)
    path = out / "report.html"
    return write_text(path, render_html(report, trial, base_dir=Path(base_dir) if base_dir is not None else out,
                                        page_dir=out))


# -- the index of many trials -------------------------------------------------------------------
def _short(text: str, limit: int = 160) -> str:
    """The first sentences of a summary, up to about ``limit`` characters (the report has the rest)."""
    if len(text) <= limit:
        return text
    cut = text.rfind(". ", 0, limit)
    return text[: cut + 1] if cut > 40 else text[: limit - 1].rstrip() + "…"


def confusion_html(reports: Sequence[Report]) -> str:
    """Labelled trials: ground truth (rows) against verdict (columns), with the agreement."""
    pairs = [(r.ground_truth.outcome_name or str(r.ground_truth.outcome), r.verdict) for r in reports
             if r.ground_truth is not None and r.ground_truth.outcome is not None]
    if not pairs:
        return ""
    truths = sorted({t for t, _ in pairs}, key=lambda n: (n != NOMINAL, n))
    verdicts = sorted({v for _, v in pairs} | set(truths), key=lambda n: (n != NOMINAL, n))
    head = "".join(f"<th>{esc(v)}</th>" for v in verdicts)
    rows = []
    for t in truths:
        cells = "".join(f"<td class='{'diag' if t == v else ''}'>{sum(1 for p in pairs if p == (t, v)) or ''}</td>"
                        for v in verdicts)
        rows.append(f"<tr><th>{esc(t)}</th>{cells}</tr>")
    agree = sum(1 for t, v in pairs if t == v)
    return (f"<h2>Verdict against ground truth</h2><p class='meta'>{agree} of {len(pairs)} labelled trials agree "
            f"({agree / len(pairs):.0%}). Rows: ground truth; columns: verdict.</p>"
            f"<table class='confusion'><thead><tr><th>truth \\ verdict</th>{head}</tr></thead><tbody>"
            + "".join(rows) + "</tbody></table>")


INDEX_SCRIPT = """
(function(){
  var table=document.getElementById('trials'),body=table.tBodies[0];
  var text=document.getElementById('filter'),verdict=document.getElementById('verdict');
  function apply(){var q=text.value.toLowerCase(),v=verdict.value,shown=0;
    [].slice.call(body.rows).forEach(function(row){
      var ok=(!q||row.textContent.toLowerCase().indexOf(q)>=0)&&(!v||row.dataset.verdict===v||
        (v==='failed'&&row.dataset.verdict!=='nominal')||(v==='disagree'&&row.dataset.agree==='no'));
      row.style.display=ok?'':'none';shown+=ok?1:0;});
    document.getElementById('shown').textContent=shown;}
  text.addEventListener('input',apply);verdict.addEventListener('change',apply);
  [].slice.call(table.tHead.rows[0].cells).forEach(function(th,k){
    if(!th.classList.contains('sortable'))return;
    th.addEventListener('click',function(){var asc=th.dataset.dir!=='asc';th.dataset.dir=asc?'asc':'desc';
      var rows=[].slice.call(body.rows);rows.sort(function(a,b){
        var x=a.cells[k].dataset.v!==undefined?a.cells[k].dataset.v:a.cells[k].textContent;
        var y=b.cells[k].dataset.v!==undefined?b.cells[k].dataset.v:b.cells[k].textContent;
        var nx=parseFloat(x),ny=parseFloat(y),c;
        if(!isNaN(nx)&&!isNaN(ny))c=nx-ny;else if(!isNaN(nx))c=-1;else if(!isNaN(ny))c=1;
        else c=x.localeCompare(y);return asc?c:-c;});
      rows.forEach(function(r){body.appendChild(r);});});});
  apply();
})();
"""


def write_index(reports: Sequence[tuple[Report, str | Path]], out_dir: str | Path,
                failed: Sequence[tuple[str, str]] = ()) -> Path:
    """Write ``out_dir/index.html``: a sortable, filterable table with one row per trial linking to its report,
    and the verdicts against the ground truth when the trials are labelled. Opens from disk, no server.

    ``failed``: (trial, reason) of trials that could not be monitored; each gets a row saying why.
    """
    out = Path(out_dir)
    rows = []
    failed_count = 0
    agree = known = 0
    for report, link in reports:
        failed_count += report.verdict != NOMINAL
        gt = report.ground_truth
        truth, agrees = "", ""
        name = _truth(report)
        if name is not None:
            if gt is not None and gt.outcome is not None:
                known += 1
                agree += name == report.verdict
                agrees = "yes" if name == report.verdict else "no"
                truth = f"{esc(name)} {'✔' if name == report.verdict else '✘'}"
            else:
                truth = esc(name)
        start = min((a.start for a in report.actions), default=report.onset or 0.0)
        if report.scores is not None and report.scores.times:
            start = min(start, report.scores.times[0])
        onset = f"t = {report.onset - start:.2f} s" if report.onset is not None else "–"
        onset_v = f"{report.onset - start:.6f}" if report.onset is not None else ""
        rows.append(f"<tr class='{'failrow' if report.verdict != NOMINAL else ''}' data-verdict='{esc(report.verdict)}'"
                    f" data-agree='{agrees}'>"
                    f"<td><a href=\"{esc(Path(link).as_posix())}\">{esc(report.trial)}</a></td>"
                    f"<td>{esc(report.task)}</td><td data-v='{esc(report.verdict)}'>{_verdict_badge(report.verdict)}</td>"
                    f"<td>{esc(report.failed_action or '–')}</td><td data-v='{onset_v}'>{onset}</td>"
                    f"<td data-v='{report.confidence:.4f}'>{report.confidence:.0%}"
                    f"{'' if report.confidence_calibrated else '*'}</td>"
                    f"<td>{truth}</td><td>{esc(_short(report.summary))}</td></tr>")
    for trial, reason in failed:
        rows.append(f"<tr class='failrow' data-verdict='not monitored' data-agree=''><td>{esc(trial)}</td><td></td>"
                    f"<td data-v='not monitored'>{_verdict_badge('not monitored')}</td>"
                    f"<td>–</td><td data-v=''>–</td><td data-v=''>–</td><td></td><td>{esc(_short(reason))}</td></tr>")
    verdicts = sorted({r.verdict for r, _ in reports} | ({"not monitored"} if failed else set()))
    options = "".join(f"<option value='{esc(v)}'>{esc(v)}</option>" for v in verdicts)
    agreement = f" · verdict agrees with the ground truth in {agree}/{known}" if known else ""
    broken = f" · {len(failed)} could not be monitored" if failed else ""
    calibrated = all(r.confidence_calibrated for r, _ in reports)
    note = "" if calibrated else "<p class='muted'>* uncalibrated confidence (a score, not a probability).</p>"
    headers = "".join(f"<th class='sortable'>{h}</th>" for h in ("trial", "task", "verdict", "failed action",
                                                                  "onset", "confidence", "ground truth"))
    body = (f"<h1>taskmon reports</h1><p class='meta'>{len(reports)} trials, {failed_count} with a "
            f"failure{agreement}{broken}</p>"
            "<div class='filters'><input id='filter' type='search' placeholder='filter: trial, action, words…'/>"
            "<select id='verdict'><option value=''>all verdicts</option><option value='failed'>any failure</option>"
            f"{'<option value=' + chr(39) + 'disagree' + chr(39) + '>disagrees with truth</option>' if known else ''}"
            f"{options}</select><span class='muted'><span id='shown'>{len(rows)}</span> shown · click a column "
            "to sort</span></div>"
            f"<table id='trials'><thead><tr>{headers}<th>summary</th></tr></thead><tbody>"
            + "".join(rows) + "</tbody></table>" + note + confusion_html([r for r, _ in reports]))
    return write_text(out / "index.html", '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"/>'
                      f"<title>taskmon reports</title><style>{CSS}</style></head><body>{body}"
                      f"<script>{INDEX_SCRIPT}</script></body></html>\n")
