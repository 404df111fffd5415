"""The ARMBench Video Defect layout (thesis ch. 6), one dataset root with many trials.

::

    root/videos/<id>.mp4
    root/annotations/<id>.json         {"label": "nominal" | "open" | "deconstruction" | ...}
    root/action_segments.parquet       optional (pyarrow, extra ``armbench``): one row per video,
                                       columns "id" (string), "actions" (binary: the per-frame
                                       action ids, as a .npy file's bytes or one uint8 per
                                       frame), optional "fps" (float) and "object_boxes"
                                       (string: JSON like object_boxes.json)

A trial is one video: its path is ``root/videos/<id>.mp4``, so
:func:`~taskmon.trial.load_trial` takes a single video and
:func:`~taskmon.trial.find_trials` lists ``root/videos`` (given ``root`` or ``root/videos``); :func:`load_armbench`
loads every trial of a root (optionally only some ids). Action ids are the
armbench_pick_place task's. The label maps to the outcome by
:data:`OUTCOMES` (0 nominal); frames are ``1 / fps`` apart, fps from the
parquet row, else the video's own rate, else 30.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from taskmon.errors import TaskmonError, TrialError
from taskmon.trial.layout import Layout, register_layout
from taskmon.trial.native import _load_json
from taskmon.trial.trial import FrameSource, Labels, Trial

OUTCOMES = {"nominal": 0, "open": 1, "deconstruction": 2, "multi_pick": 3}
SEGMENTS = "action_segments.parquet"
DEFAULT_FPS = 30.0


def _root_of(video: Path) -> Path:
    return video.parent.parent


def is_armbench_video(path: Path) -> bool:
    path = Path(path)
    return (path.is_file() and path.suffix.lower() == ".mp4" and path.parent.name == "videos"
            and (_root_of(path) / "annotations" / f"{path.stem}.json").exists())


def is_armbench_root(path: Path) -> bool:
    path = Path(path)
    return (path / "videos").is_dir() and (path / "annotations").is_dir()


def armbench_ids(root: str | Path) -> list[str]:
    root = Path(root)
    if not is_armbench_root(root):
        raise TrialError(f"{root}: not an ARMBench root (needs videos/ and annotations/)")
    return sorted(p.stem for p in (root / "videos").glob("*.mp4"))


def read_segments(root: str | Path) -> dict[str, dict]:
    """id -> {"actions": (M,) int array, "fps": float | None, "object_boxes": dict | None} from the parquet file."""
    path = Path(root) / SEGMENTS
    if not path.exists():
        return {}
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise TaskmonError(f"{path}: reading ARMBench action segments needs the optional 'pyarrow' package: "
                           f"pip install 'taskmon[armbench]'") from None
    try:
        table = pq.read_table(path)
    except Exception as exc:  # noqa: BLE001 - pyarrow raises several types for a broken file
        raise TrialError(f"{path}: not a readable parquet file ({type(exc).__name__}: {exc})") from None
    columns = table.column_names
    for needed in ("id", "actions"):
        if needed not in columns:
            raise TrialError(f"{path}: has no column {needed!r} (columns: {columns})")
    rows = table.to_pylist()
    out: dict[str, dict] = {}
    for i, row in enumerate(rows):
        blob = row["actions"]
        if not isinstance(blob, (bytes, bytearray)):
            raise TrialError(f"{path}: row {i}: 'actions' must be bytes, got {type(blob).__name__}")
        if bytes(blob[:6]) == b"\x93NUMPY":
            try:
                actions = np.load(io.BytesIO(blob), allow_pickle=False)
            except (ValueError, OSError, EOFError) as exc:
                raise TrialError(f"{path}: row {i}: 'actions' is not a readable .npy array ({exc})") from None
        else:
            actions = np.frombuffer(bytes(blob), dtype=np.uint8)
        if actions.ndim != 1 or not np.issubdtype(actions.dtype, np.integer):
            raise TrialError(f"{path}: row {i}: 'actions' must be a 1-D integer array, got {actions.dtype} "
                             f"{actions.shape}")
        boxes = row.get("object_boxes")
        if boxes is not None:
            try:
                boxes = json.loads(boxes)
            except (TypeError, json.JSONDecodeError) as exc:
                raise TrialError(f"{path}: row {i}: 'object_boxes' is not JSON ({exc})") from None
        fps = row.get("fps")
        out[str(row["id"])] = {"actions": actions.astype(np.int64), "fps": float(fps) if fps else None,
                               "object_boxes": boxes}
    return out


def _boxes(raw: object, m: int, where: str) -> dict[str, np.ndarray]:
    if not isinstance(raw, dict):
        raise TrialError(f"{where}: object_boxes must be {{object name: [box per frame]}}")
    out = {}
    for name, per_frame in raw.items():
        try:
            arr = np.array([[np.nan] * 4 if b is None else b for b in per_frame], dtype=np.float64)
        except (TypeError, ValueError):
            raise TrialError(f"{where}: object {name!r}: boxes must be [x0, y0, x1, y1] or null per frame") from None
        if arr.shape != (m, 4):
            raise TrialError(f"{where}: object {name!r} has shape {arr.shape}, expected ({m}, 4)")
        out[str(name)] = arr
    return out


def _video_fps(path: Path) -> float | None:
    import cv2

    capture = cv2.VideoCapture(str(path))
    fps = capture.get(cv2.CAP_PROP_FPS) if capture.isOpened() else 0.0
    capture.release()
    return float(fps) if fps and np.isfinite(fps) and fps > 0 else None


def _load(video: Path, segments: dict[str, dict]) -> Trial:
    root = _root_of(video)
    trial_id = video.stem
    annotation_path = root / "annotations" / f"{trial_id}.json"
    annotation = _load_json(annotation_path)
    if not isinstance(annotation, dict) or not isinstance(annotation.get("label"), str):
        raise TrialError(f"{annotation_path}: expected {{\"label\": \"nominal\" | \"open\" | \"deconstruction\"}}")
    label = annotation["label"].strip().lower()
    labels = Labels(outcome=OUTCOMES.get(label), outcome_name=label)
    frames = FrameSource.from_video(video)
    m = len(frames)
    if m == 0:
        raise TrialError(f"{video}: the video has no frames")
    segment = segments.get(trial_id, {})
    fps = segment.get("fps") or _video_fps(video) or DEFAULT_FPS
    actions = segment.get("actions")
    where = f"{root / SEGMENTS} (id {trial_id})"
    if actions is not None and len(actions) != m:
        raise TrialError(f"{where}: has {len(actions)} per-frame actions but {video} has {m} frames")
    boxes = _boxes(segment["object_boxes"], m, where) if segment.get("object_boxes") is not None else {}
    return Trial(name=trial_id, frame_times=np.arange(m, dtype=np.float64) / fps, frames=frames, actions=actions,
                 object_boxes=boxes, labels=labels, task="armbench_pick_place", robot="armbench", path=video)


def load_armbench_video(path: str | Path) -> Trial:
    video = Path(path)
    return _load(video, read_segments(_root_of(video)))


def load_armbench(root: str | Path, ids: list[str] | None = None) -> list[Trial]:
    """Every trial of an ARMBench root (reading the segments file once), or only ``ids``."""
    root = Path(root)
    known = armbench_ids(root)
    wanted = known if ids is None else list(ids)
    missing = [i for i in wanted if i not in known]
    if missing:
        raise TrialError(f"{root / 'videos'}: no video for ids {missing[:5]}")
    segments = read_segments(root)
    return [_load(root / "videos" / f"{i}.mp4", segments) for i in wanted]


register_layout(Layout("armbench", is_armbench_video, load_armbench_video))
