"""A self-contained HTML rendering of a failure report, for the operator.

One file, ``report.html``, that opens anywhere without a network: the
verdict and its explanation in plain words with the task's recovery hint
first (what an operator needs), then the evidence: the action timeline as
coloured bands with the onset marked, one score curve per detector with its
threshold (inline SVG, no JavaScript), key frames at the onset and at the
action boundaries (embedded JPEGs), the per-action table with every
detector's evidence, and the monitor's own health and timings.

Times are shown in seconds since the trial's first frame, the clock the
expectation sentences use ("at t=4.20 s"), whatever the recording's epoch.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from taskmon.common import NOMINAL
from taskmon.report.model import ActionReport, Report
from taskmon.trial.trial import Trial

#: Action band colours (colour-blind friendly, light enough for dark text).
PALETTE = ("#8ecae6", "#ffb703", "#90be6d", "#cdb4db", "#f4a261", "#a8dadc", "#e9c46a", "#b5e48c",
           "#ffc8dd", "#bde0fe", "#d4a373", "#c7f9cc")
DETECTOR_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22")
FAIL = "#d62828"
OK = "#2a9d8f"
MAX_KEY_FRAMES = 24
THUMB_WIDTH = 320

WIDTH, LEFT, RIGHT = 1000, 130, 20  # SVG geometry (viewBox units)


def esc(value: object) -> str:
    return html.escape("" if value is None else str(value), quote=True)


def _finite(value: float | None) -> bool:
    return value is not None and isinstance(value, (int, float)) and math.isfinite(value)


class _Axis:
    """Maps trial time to SVG x."""

    def __init__(self, t0: float, t1: float) -> None:
        self.t0, self.t1 = t0, max(t1, t0 + 1e-6)

    def x(self, t: float) -> float:
        return LEFT + (t - self.t0) / (self.t1 - self.t0) * (WIDTH - LEFT - RIGHT)

    def ticks(self, y: float, height: float) -> str:
        span = self.t1 - self.t0
        step = next((s for s in (0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 30, 60, 120, 300, 600, 1800, 3600)
                     if span / s <= 12), 7200)
        out = []
        t = math.ceil(self.t0 / step) * step
        while t <= self.t1 + 1e-9:
            x = self.x(t)
            out.append(f'<line x1="{x:.1f}" y1="{y - height:.1f}" x2="{x:.1f}" y2="{y:.1f}" class="grid"/>'
                       f'<text x="{x:.1f}" y="{y + 14:.1f}" class="tick" text-anchor="middle">{t - self.t0:g}</text>')
            t += step
        return "".join(out)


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
                         f'{esc(a.verdict)} at {a.onset - axis.t0:.2f} s</text>')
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
    return (f'<svg viewBox="0 0 {WIDTH} {height}" class="chart" role="img" aria-label="action timeline">'
            + "".join(rows) + axis.ticks(y + 2, y - 10) +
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
        parts.append(f'<text x="{LEFT - 8}" y="{y0 + panel / 2}" class="label" text-anchor="end">{esc(label)}</text>'
                     f'<text x="{LEFT - 8}" y="{y0 + panel / 2 + 15}" class="small" text-anchor="end">'
                     f'peak {peak:.2f}</text>'
                     + (f'<text x="{LEFT - 8}" y="{y0 + panel / 2 + 28}" class="small" text-anchor="end">'
                        f'{esc(raw)}</text>' if raw else "")
                     + f'<text x="{LEFT + 3}" y="{y0 + 11}" class="small">{y_max:g}</text>'
                     f'<text x="{LEFT + 3}" y="{y0 + panel - 3}" class="small">0</text>')
    height = top + len(series) * (panel + gap) + 10
    parts.append(axis.ticks(height - 14, height - 14 - top))
    parts.append(f'<text x="{WIDTH - RIGHT}" y="{height + 16}" class="tick" text-anchor="end">'
                 "time since trial start (s)</text>")
    return (f'<svg viewBox="0 0 {WIDTH} {height + 22}" class="chart" role="img" aria-label="score curves">'
            + "".join(parts) + "</svg>")


# -- key frames ---------------------------------------------------------------------------------
def key_frame_list(report: Report) -> list[tuple[int, str, bool]]:
    """(frame, caption, is_onset) at the onsets first, then the action boundaries; at most MAX_KEY_FRAMES."""
    chosen: dict[int, tuple[str, bool]] = {}
    for a in report.actions:
        if a.verdict != NOMINAL and a.onset_frame is not None:
            chosen.setdefault(a.onset_frame, (f"onset of {a.verdict} in '{a.name}'", True))
    for a in sorted(report.actions, key=lambda a: a.verdict == NOMINAL):
        for frame, what in ((a.start_frame, "start"), (a.end_frame, "end")):
            chosen.setdefault(frame, (f"{what} of '{a.name}'", False))
        for frame in a.key_frames:
            chosen.setdefault(frame, (f"in '{a.name}'", False))
        if len(chosen) >= MAX_KEY_FRAMES:
            break
    items = [(f, c, o) for f, (c, o) in chosen.items()][:MAX_KEY_FRAMES]
    return sorted(items)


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
    for frame, caption, onset in key_frame_list(report):
        if not 0 <= frame < len(trial.frames):
            continue
        try:
            uri = jpeg_data_uri(trial.frames[frame])
        except Exception as exc:  # noqa: BLE001 - a bad frame must not lose the whole report
            cells.append(f"<figure><figcaption>frame {frame}: cannot decode ({esc(exc)})</figcaption></figure>")
            continue
        t = float(trial.frame_times[frame]) - t0 if frame < trial.n_frames else float("nan")
        cls = ' class="onset"' if onset else ""
        cells.append(f'<figure{cls}><img src="{uri}" alt="frame {frame}"/>'
                     f"<figcaption>{esc(caption)}<br/>frame {frame}, t = {t:.2f} s</figcaption></figure>")
    return '<div class="frames">' + "".join(cells) + "</div>" if cells else "<p class='muted'>No key frames.</p>"


# -- text sections --------------------------------------------------------------------------------
def _verdict_badge(verdict: str) -> str:
    colour = OK if verdict == NOMINAL else "#8a8a8a" if verdict in ("unmonitored", "not monitored") else FAIL
    return f'<span class="badge" style="background:{colour}">{esc(verdict)}</span>'


def _seconds(t: float | None, t0: float) -> str:
    return "–" if not _finite(t) else f"{t - t0:.2f} s"  # type: ignore[operator]


def explanation_html(report: Report, t0: float) -> str:
    failed = [a for a in report.actions if a.verdict != NOMINAL]
    if not failed:
        return (f'<div class="verdict ok"><p class="big">{esc(report.summary or "All actions ran as expected.")}'
                "</p></div>")
    blocks = []
    for a in failed:
        recovery = (f'<p class="recovery"><b>What to do:</b> {esc(a.recovery)}</p>' if a.recovery else "")
        blocks.append(
            f'<div class="verdict fail"><h3>{esc(a.verdict.replace("_", " "))} during “{esc(a.name)}” '
            f"at {_seconds(a.onset, t0)}</h3><p class='big'>{esc(a.explanation)}</p>{recovery}"
            f"<p class='muted'>confidence {a.confidence:.0%}; seen by {esc(', '.join(a.contributing) or 'none')}"
            "</p></div>")
    return "".join(blocks)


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
    for a in report.actions:
        predicted = f" <span class='muted'>(predicted, {a.predicted.confidence:.0%})</span>" if a.predicted else ""
        rows.append(f"<tr class='{'failrow' if a.verdict != NOMINAL else ''}'><td>{esc(a.name)}{predicted}</td>"
                    f"<td class='t'>{_seconds(a.start, t0)}</td><td class='t'>{_seconds(a.end, t0)}</td>"
                    f"<td>{_verdict_badge(a.verdict)}</td><td class='t'>{_seconds(a.onset, t0)}</td>"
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


def _ground_truth_line(report: Report) -> str:
    gt = report.ground_truth
    if gt is None or (gt.outcome is None and not gt.anomalies):
        return ""
    truth = gt.outcome_name or (str(gt.outcome) if gt.outcome is not None else "anomalous")
    agrees = (truth == report.verdict) if gt.outcome is not None else None
    mark = "" if agrees is None else (" ✔ agrees" if agrees else " ✘ differs")
    return f"<p>Ground truth recorded with the trial: <b>{esc(truth)}</b>{mark}</p>"


CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:24px auto;max-width:1100px;color:#1d1d1d;
 padding:0 16px;line-height:1.4}
h1{margin:0 0 4px 0;font-size:26px}h2{margin-top:32px;border-bottom:1px solid #ddd;padding-bottom:4px;font-size:20px}
.badge{color:#fff;border-radius:4px;padding:2px 8px;font-weight:600;font-size:14px;white-space:nowrap}
.verdict{border-radius:6px;padding:12px 16px;margin:12px 0}.verdict h3{margin:0 0 6px 0;font-size:19px}
.verdict.fail{background:#fdecea;border-left:6px solid #d62828}.verdict.ok{background:#e8f5f2;border-left:6px solid #2a9d8f}
.big{font-size:16px;margin:4px 0}.recovery{font-size:16px;background:#fff7e0;padding:6px 10px;border-radius:4px}
.muted{color:#666;font-size:13px}.chart{width:100%;height:auto;display:block}
.chart text{font-family:system-ui,sans-serif}.label{font-size:13px;fill:#222}.band{font-size:13px;fill:#111;font-weight:600}
.tick{font-size:11px;fill:#555}.small{font-size:10px;fill:#666}.onset{font-size:12px;fill:#d62828;font-weight:700}
.grid{stroke:#e6e6e6}.panel{fill:#fafafa;stroke:#ddd}.boundary{stroke:#bbb;stroke-dasharray:3 3}
.threshold{stroke:#d62828;stroke-width:1.2;stroke-dasharray:6 4}.thr{font-size:10px;fill:#d62828}
table{border-collapse:collapse;width:100%;font-size:14px}th,td{border-bottom:1px solid #e5e5e5;padding:6px 8px;
 text-align:left;vertical-align:top}td.t{white-space:nowrap}th{background:#f3f3f3}table.narrow{width:auto}
td ul{margin:0;padding-left:16px}.failrow{background:#fff5f5}.fired{color:#d62828;font-weight:600}
.degraded{color:#9a6700}.quiet{color:#666}
.frames{display:flex;flex-wrap:wrap;gap:10px}figure{margin:0;width:320px;font-size:12px}
figure img{width:100%;border:1px solid #ccc;border-radius:3px}figure.onset img{border:3px solid #d62828}
.meta{color:#444;font-size:14px}.legend span{display:inline-block;margin-right:12px;font-size:13px}
.legend i{display:inline-block;width:14px;height:10px;margin-right:4px;vertical-align:middle}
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


def render_html(report: Report, trial: Trial | None = None, base_dir: Path | None = None) -> str:
    """The report as one HTML document (string); ``base_dir`` resolves relative artifact paths."""
    t0, t1 = _time_range(report, trial)
    axis = _Axis(t0, t1)
    colours = action_colours(report)
    legend = "".join(f'<span><i style="background:{c}"></i>{esc(n)}</span>' for n, c in colours.items())
    onset = f" at {_seconds(report.onset, t0)}" if report.onset is not None else ""
    where = f" during “{esc(report.failed_action)}”{onset}" if report.failed_action else ""
    video = [a for a in report.artifacts if a.kind == "video"]
    video_link = "".join(f'<p><a href="{esc(a.path)}">{esc(a.caption or "annotated video")}</a></p>' for a in video)
    body = f"""
<h1>{esc(report.task)} · trial {esc(report.trial)}</h1>
<p class="meta">Verdict {_verdict_badge(report.verdict)}{where} · confidence {report.confidence:.0%} ·
 {len(report.actions)} actions · taskmon {esc(report.taskmon_version)}</p>
{_ground_truth_line(report)}
<h2>What happened</h2>
{explanation_html(report, t0)}
<h2>Action timeline</h2>
<div class="legend">{legend}</div>
{timeline_svg(report, trial, axis)}
<h2>Scores per detector</h2>
<p class="muted">Normalised scores: 0 is typical of nominal trials, 1 (dashed red line) is the detector's calibrated
 threshold; an alarm is a score at or above 1. Dotted grey lines are action boundaries, red dotted lines failure onsets.</p>
{scores_svg(report, axis)}
<h2>Key frames</h2>
{key_frames_html(report, trial, t0)}
{video_link}
{artifact_images_html(report, base_dir)}
<h2>Actions</h2>
{actions_table(report, t0)}
<h2>Monitor health and timings</h2>
{health_html(report)}
"""
    title = f"taskmon · {report.task} · {report.trial} · {report.verdict}"
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"/><title>{esc(title)}</title>'
            f'<meta name="viewport" content="width=device-width, initial-scale=1"/><style>{CSS}</style></head>'
            f"<body>{body}</body></html>\n")


def write_html(report: Report, trial: Trial | None, out_dir: str | Path) -> Path:
    """Write ``out_dir/report.html`` (self-contained) and return its path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "report.html"
    path.write_text(render_html(report, trial, base_dir=out), encoding="utf-8")
    return path


def _short(text: str, limit: int = 160) -> str:
    """The first sentences of a summary, up to about ``limit`` characters (the report has the rest)."""
    if len(text) <= limit:
        return text
    cut = text.rfind(". ", 0, limit)
    return text[: cut + 1] if cut > 40 else text[: limit - 1].rstrip() + "…"


def write_index(reports: Sequence[tuple[Report, str | Path]], out_dir: str | Path,
                failed: Sequence[tuple[str, str]] = ()) -> Path:
    """Write ``out_dir/index.html``: one row per trial with its verdict, linking to each report.

    ``failed``: (trial, reason) of trials that could not be monitored; each gets a row saying why.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    failed_count = 0
    agree = known = 0
    for report, link in reports:
        failed_count += report.verdict != NOMINAL
        gt = report.ground_truth
        truth = ""
        if gt is not None and (gt.outcome is not None or gt.anomalies):
            name = gt.outcome_name or (str(gt.outcome) if gt.outcome is not None else "anomalous")
            if gt.outcome is not None:
                known += 1
                agree += name == report.verdict
                truth = f"{esc(name)} {'✔' if name == report.verdict else '✘'}"
            else:
                truth = esc(name)
        start = min((a.start for a in report.actions), default=0.0)
        onset = f"{report.onset - start:.2f} s" if report.onset is not None else "–"
        rows.append(f"<tr class='{'failrow' if report.verdict != NOMINAL else ''}'>"
                    f"<td><a href=\"{esc(Path(link).as_posix())}\">{esc(report.trial)}</a></td>"
                    f"<td>{esc(report.task)}</td><td>{_verdict_badge(report.verdict)}</td>"
                    f"<td>{esc(report.failed_action or '–')}</td><td>{onset}</td><td>{report.confidence:.0%}</td>"
                    f"<td>{truth}</td><td>{esc(_short(report.summary))}</td></tr>")
    for trial, reason in failed:
        rows.append(f"<tr class='failrow'><td>{esc(trial)}</td><td></td><td>{_verdict_badge('not monitored')}</td>"
                    f"<td>–</td><td>–</td><td>–</td><td></td><td>{esc(_short(reason))}</td></tr>")
    agreement = f" · verdict agrees with the ground truth in {agree}/{known}" if known else ""
    broken = f" · {len(failed)} could not be monitored" if failed else ""
    body = (f"<h1>taskmon reports</h1><p class='meta'>{len(reports)} trials, {failed_count} with a "
            f"failure{agreement}{broken}</p>"
            "<table><thead><tr><th>trial</th><th>task</th><th>verdict</th><th>failed action</th><th>onset</th>"
            "<th>confidence</th><th>ground truth</th><th>summary</th></tr></thead><tbody>"
            + "".join(rows) + "</tbody></table>")
    path = out / "index.html"
    path.write_text(f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"/><title>taskmon reports</title>'
                    f"<style>{CSS}</style></head><body>{body}</body></html>\n", encoding="utf-8")
    return path
