"""The trial's video annotated with what the monitor thought, frame by frame.

Every frame gets a banner with the time, the current action and its verdict
so far (nominal until the failure's onset, then the failure mode in red), a
bar per detector showing its normalised score against the threshold, and a
strip at the bottom with the action timeline and a cursor. A trial without
video gets the same annotations on a plain background, so the video always
has one frame per trial frame. The regions a detector measured (the
``box`` of its signal traces, :mod:`taskmon.report.traces`) are outlined,
the one that deviates most after a failure's onset in red; over a failure
(its action and the actions folded into it) the boxes its violated object
expectations read are drawn as on the key frames (the object in red, what
it is compared with in amber).

Written in a format browsers play, so that ``report.html`` embeds it with a
``<video>`` element: an ``.mp4`` path gets H.264 through PyAV (the
``report`` extra: fast, a 10 s 320x240 video in well under 1 MB), a
``.webm`` path VP8 (through PyAV, or OpenCV's FFmpeg without it, which has
no bit-rate control: bigger and slower). Without PyAV an ``.mp4`` path gets
OpenCV's ``mp4v``, which desktop players read and browsers refuse.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from taskmon.atomic import write_with
from taskmon.common import NOMINAL
from taskmon.errors import TrialError
from taskmon.report.model import Report
from taskmon.report.traces import deviating_region, region_boxes
from taskmon.trial.native import check_video_written
from taskmon.trial.trial import Trial

_BG = (40, 40, 40)
#: fourcc per codec name; WebM for browsers, mp4v for an .mp4 path (desktop players).
#: codec name -> (PyAV encoder, OpenCV fourcc or None when OpenCV cannot write it, container suffix)
CODECS = {"h264": ("libx264", None, ".mp4"), "vp8": ("libvpx", "VP80", ".webm"),
          "vp9": ("libvpx-vp9", "VP90", ".webm"), "mp4v": (None, "mp4v", ".mp4")}
H264_CRF = "26"  # x264 quality: the banner's small text stays sharp, a 10 s 320x240 video is well under 1 MB
BITS_PER_PIXEL = 0.12  # VP8/VP9 through PyAV: target bit rate per pixel and frame


def pyav_available(encoder: str = "libx264") -> bool:
    """PyAV (the ``report`` extra) is installed and its FFmpeg has ``encoder``."""
    try:
        import av
    except ImportError:
        return False
    try:
        av.codec.Codec(encoder, "w")
    except Exception:  # noqa: BLE001 - an FFmpeg build without the encoder
        return False
    return True


def default_codec(suffix: str) -> str:
    """H.264 through PyAV for .mp4 when installed (browsers play it), else OpenCV's mp4v; VP9 (PyAV) or VP8
    (OpenCV) for .webm."""
    if suffix.lower() == ".webm":  # PyAV's libvpx encodes VP9 in real-time mode 20x faster than VP8 here
        return "vp9" if pyav_available("libvpx-vp9") else "vp8"
    return "h264" if pyav_available() else "mp4v"


def video_file_name() -> str:
    """The annotated video's file name beside report.json: a format browsers play, written fast."""
    return "annotated.mp4" if pyav_available() else "annotated.webm"


def plays_in_browsers(path: Path) -> bool:
    """A WebM, or an mp4 holding H.264 (``avc1``), not OpenCV's mp4v which browsers refuse."""
    if path.suffix.lower() == ".webm":
        return True
    if path.suffix.lower() != ".mp4":
        return False
    try:
        data = path.read_bytes()
    except OSError:
        return False
    return b"avc1" in data[:65536] or b"avc1" in data[-65536:]


class _PyAVWriter:
    def __init__(self, path: Path, codec: str, fps: float, size: tuple[int, int]) -> None:
        import av

        self._av = av
        self.container = av.open(str(path), "w", format="mp4" if CODECS[codec][2] == ".mp4" else "webm",
                                 options={"movflags": "+faststart"} if codec == "h264" else {})
        rate = Fraction(fps).limit_denominator(1001)
        self.stream = self.container.add_stream(CODECS[codec][0], rate=rate)
        self.stream.width, self.stream.height = size
        self.stream.pix_fmt = "yuv420p"
        if codec == "h264":
            self.stream.options = {"preset": "veryfast", "crf": H264_CRF}
        else:
            self.stream.bit_rate = int(max(200_000, BITS_PER_PIXEL * size[0] * size[1] * fps))
            self.stream.options = {"deadline": "realtime", "cpu-used": "8"}
        self.count = 0

    def write(self, bgr: np.ndarray) -> None:
        frame = self._av.VideoFrame.from_ndarray(bgr, format="bgr24")
        frame.pts = self.count
        self.count += 1
        for packet in self.stream.encode(frame):
            self.container.mux(packet)

    def release(self) -> None:
        try:
            for packet in self.stream.encode():
                self.container.mux(packet)
        finally:
            self.container.close()


def check_webm_written(path: Path, frames: int, shown_as: Path | None = None) -> None:
    """A finished WebM starts with the EBML header and decodes to every frame written (a full disk cuts it)."""
    import cv2

    whole = False
    if path.exists() and path.stat().st_size > 4:
        with open(path, "rb") as handle:
            whole = handle.read(4) == b"\x1a\x45\xdf\xa3"
        if whole:
            capture = cv2.VideoCapture(str(path))
            count = 0
            try:
                while capture.grab():
                    count += 1
            finally:
                capture.release()
            whole = count == frames
    if not whole:
        raise TrialError(f"{shown_as or path}: the video writer could not write all {frames} frames "
                         f"(disk full or file size limit?); nothing was written at this path")


@contextlib.contextmanager
def _quiet_stderr() -> Iterator[None]:
    """OpenCV's FFmpeg backend prints (with fprintf, past any log level) that WebM carries no fourcc tag:
    true and harmless, so the file descriptor 2 goes to /dev/null while the writer opens."""
    try:
        saved = os.dup(2)
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _hex_bgr(colour: str) -> tuple[int, int, int]:
    colour = colour.lstrip("#")
    r, g, b = (int(colour[i:i + 2], 16) for i in (0, 2, 4))
    return b, g, r


def _timeline_lookup(report: Report, times: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """Per trial frame: fused score, per-detector scores, from the (possibly decimated) score timeline."""
    n = len(times)
    timeline = report.scores
    if timeline is None or not timeline.times:
        return np.full(n, np.nan), {}, np.zeros(n, dtype=bool)
    t = np.asarray(timeline.times, dtype=np.float64)
    idx = np.clip(np.searchsorted(t, times + 1e-9, side="right") - 1, 0, len(t) - 1)

    def arr(values: list[float | None]) -> np.ndarray:
        return np.array([np.nan if v is None else v for v in values], dtype=np.float64)[idx]

    fused = arr(timeline.fused)
    detectors = {name: arr(values) for name, values in timeline.detectors.items()}
    known = times + 1e-9 >= t[0]
    return fused, detectors, known


def write_annotated_video(report: Report, trial: Trial, out_path: str | Path, fps: float | None = None,
                          width: int | None = None, codec: str | None = None) -> Path:
    """Write the annotated video (one frame per trial frame) to ``out_path`` and return it.

    ``codec``: ``vp8`` (default for a ``.webm`` path), ``vp9``, or ``mp4v`` (default for ``.mp4``).
    """
    import cv2

    from taskmon.report.html import DETECTOR_COLOURS, action_colours, draw_object_boxes, object_check_spans

    out = Path(out_path)
    webm = out.suffix.lower() == ".webm"
    codec = codec or default_codec(out.suffix)
    if codec not in CODECS:
        raise TrialError(f"{out}: unknown video codec {codec!r}, expected one of {', '.join(CODECS)}")
    if CODECS[codec][2] != out.suffix.lower():
        raise TrialError(f"{out}: codec {codec!r} does not go in a {out.suffix or 'suffix-less'} file "
                         f"(h264 and mp4v in .mp4, vp8 and vp9 in .webm)")
    encoder, fourcc, _ = CODECS[codec]
    use_pyav = encoder is not None and pyav_available(encoder)
    if not use_pyav and fourcc is None:
        raise TrialError(f"{out}: writing {codec} needs PyAV (pip install 'taskmon[report]'); or write a .webm")
    n = trial.n_frames
    if n == 0:
        raise TrialError(f"trial {trial.name!r} has no frames: nothing to annotate")
    fps = fps or (trial.fps if math.isfinite(trial.fps) and trial.fps > 0 else 30.0)
    first = trial.frames[0] if trial.frames is not None else None
    if first is not None:
        h0, w0 = first.shape[:2]
    else:
        w0, h0 = 640, 360
    w = int(width or min(max(w0, 320), 960))
    h_img = max(2, int(round(h0 * w / w0)))
    detectors = list(report.scores.detectors) if report.scores is not None else []
    banner = 46 + 20 * len(detectors)
    strip = 28
    h = h_img + banner + strip
    w, h = w + w % 2, h + h % 2
    times = trial.frame_times
    t0, t1 = float(times[0]), float(times[-1])
    fused, scores, known = _timeline_lookup(report, times)
    colours = {name: _hex_bgr(c) for name, c in action_colours(report).items()}
    det_colours = {name: _hex_bgr(DETECTOR_COLOURS[i % len(DETECTOR_COLOURS)]) for i, name in enumerate(detectors)}
    frame_action = np.full(n, -1, dtype=np.int64)
    for k, a in enumerate(report.actions):
        frame_action[max(0, a.start_frame): min(n, a.end_frame + 1)] = k
    strip_img = np.full((strip, w, 3), _BG, dtype=np.uint8)
    span = max(t1 - t0, 1e-6)
    for a in report.actions:
        x0, x1 = int((a.start - t0) / span * (w - 1)), int((a.end - t0) / span * (w - 1))
        cv2.rectangle(strip_img, (x0, 4), (max(x1, x0 + 1), strip - 5), colours[a.name], -1)
        if a.verdict != NOMINAL:
            cv2.rectangle(strip_img, (x0, 4), (max(x1, x0 + 1), strip - 5), (40, 40, 214), 2)
    font = cv2.FONT_HERSHEY_SIMPLEX
    spans = object_check_spans(report)  # the violated object expectations whose boxes go on the frames

    def draw(tmp: Path) -> None:
        writer: Any
        if use_pyav:
            writer = _PyAVWriter(tmp, codec, float(fps), (w, h))
        else:
            with _quiet_stderr():
                writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*fourcc), float(fps), (w, h))
            if not writer.isOpened():
                raise TrialError(f"{out}: OpenCV cannot write a {codec} video here (its FFmpeg lacks the encoder)")
        try:
            for i in range(n):
                canvas = np.full((h, w, 3), _BG, dtype=np.uint8)
                if trial.frames is not None:
                    image = cv2.cvtColor(np.asarray(trial.frames[i], dtype=np.uint8), cv2.COLOR_RGB2BGR)
                    canvas[banner:banner + h_img, :w] = cv2.resize(image, (w, h_img))
                t = float(times[i])
                violated = {n for start, end, names in spans if start - 1e-9 <= t <= end + 1e-9 for n in names}
                if violated:
                    draw_object_boxes(report, i, canvas[banner:banner + h_img, :], violated, max(1, w // 320),
                                      bgr=True, source_size=(w0, h0))
                deviating = deviating_region(report, i, t)
                for tr, box in region_boxes(report, i):
                    whole = tr.image_size is not None and box[0] <= 0 and box[1] <= 0 \
                        and box[2] >= tr.image_size[0] and box[3] >= tr.image_size[1]
                    if deviating != tr.name and (whole or tr.name.startswith("missing_motion:")):
                        continue  # each region once (not the whole image) unless it is the deviating one
                    sx = w / float(tr.image_size[0]) if tr.image_size else w / float(w0)
                    sy = h_img / float(tr.image_size[1]) if tr.image_size else h_img / float(h0)
                    x0, y0, x1, y1 = (int(round(box[0] * sx)), banner + int(round(box[1] * sy)),
                                      int(round(box[2] * sx)) - 1, banner + int(round(box[3] * sy)) - 1)
                    red = tr.name == deviating
                    cv2.rectangle(canvas, (x0, y0), (x1, y1), (40, 40, 230) if red else (200, 200, 200),
                                  2 if red else 1)
                    region = tr.name.split(":", 1)[-1]
                    cv2.putText(canvas, region, (x0 + 3, y0 + 12), font, 0.38,
                                (40, 40, 230) if red else (220, 220, 220), 1, cv2.LINE_AA)
                k = int(frame_action[i])
                action = report.actions[k] if k >= 0 else None
                failed_now = action is not None and action.verdict != NOMINAL and action.onset is not None \
                    and t + 1e-9 >= action.onset
                verdict = action.verdict if failed_now else NOMINAL  # type: ignore[union-attr]
                name = action.name if action is not None else "no action"
                cv2.putText(canvas, f"t={t - t0:6.2f}s  {name}", (8, 22), font, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
                badge = (40, 40, 214) if failed_now else (143, 157, 42)
                text = verdict.upper() if failed_now else "nominal"
                (tw, _), _ = cv2.getTextSize(text, font, 0.6, 2)
                cv2.rectangle(canvas, (w - tw - 18, 6), (w - 6, 30), badge, -1)
                cv2.putText(canvas, text, (w - tw - 12, 24), font, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
                value = fused[i] if known[i] else float("nan")
                cv2.putText(canvas, f"fused {value:5.2f}" if math.isfinite(value) else "fused  -", (8, 40), font, 0.45,
                            (220, 220, 220), 1, cv2.LINE_AA)
                bar_x, bar_w = 190, w - 200
                for j, det in enumerate(detectors):
                    y = 48 + 20 * j
                    v = scores[det][i] if known[i] else float("nan")
                    cv2.putText(canvas, det[:22], (8, y + 12), font, 0.42, (230, 230, 230), 1, cv2.LINE_AA)
                    cv2.rectangle(canvas, (bar_x, y + 2), (bar_x + bar_w, y + 14), (70, 70, 70), -1)
                    if math.isfinite(v):
                        frac = min(max(v, 0.0), 2.0) / 2.0  # bar spans 0..2, threshold (1) in the middle
                        colour = (40, 40, 214) if v >= 1.0 else det_colours[det]
                        cv2.rectangle(canvas, (bar_x, y + 2), (bar_x + int(frac * bar_w), y + 14), colour, -1)
                    xt = bar_x + bar_w // 2
                    cv2.line(canvas, (xt, y), (xt, y + 16), (255, 255, 255), 1)
                canvas[h - strip:h - strip + strip_img.shape[0]] = strip_img
                xc = int((t - t0) / span * (w - 1))
                cv2.line(canvas, (xc, h - strip), (xc, h - 1), (255, 255, 255), 2)
                writer.write(canvas)
        finally:
            writer.release()
        if webm:
            check_webm_written(tmp, n, shown_as=out)
        else:
            check_video_written(tmp, n, shown_as=out)

    return write_with(out, draw)
