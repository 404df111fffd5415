"""Reader and writer of the native trial format (DESIGN.md, "Native trial format").

The layout is the Handover Failure Detection dataset's (thesis Table A.4),
so that public dataset loads as it is, plus optional files the simulator
and other datasets provide. The reader checks what it reads and names the
file and the index of the first bad value.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from taskmon.atomic import atomic_folder
from taskmon.errors import TaskmonError, TrialError
from taskmon.trial.trial import (
    GRIPPER,
    JOINT_EFFORTS,
    JOINT_POSITIONS,
    JOINT_VELOCITIES,
    TACTILE,
    WRENCH,
    WRENCH_AXES,
    FrameSource,
    Labels,
    Stream,
    Trial,
)

VIDEO = "head_cam.mp4"
VIDEO_TIMES = "head_cam_ts.npy"


def is_native_trial(path: Path) -> bool:
    return (Path(path) / VIDEO_TIMES).exists()


def _load_npy(folder: Path, name: str, required: bool = False, allow_pickle: bool = False) -> np.ndarray | None:
    path = folder / name
    if not path.exists():
        if required:
            raise TrialError(f"{path}: required file is missing")
        return None
    try:
        return np.load(path, allow_pickle=allow_pickle)
    except Exception as exc:  # a corrupt header or body fails in numpy's parser in many ways
        raise TrialError(f"{path}: not a readable .npy array ({exc})") from None


def _load_json(path: Path) -> object | None:
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise TrialError(f"{path}: not valid JSON ({exc})") from None


def _names(names: np.ndarray, path: Path) -> tuple[str, ...]:
    if names.dtype.kind not in "US":
        raise TrialError(f"{path}: expected an array of joint names (strings), got dtype {names.dtype}")
    try:
        return tuple(str(n) for n in names.reshape(-1))
    except (SystemError, UnicodeError, ValueError):  # a corrupt file decodes to invalid code points
        raise TrialError(f"{path}: joint names are not valid text") from None


def check_times(times: np.ndarray, path: Path, strictly: bool = True) -> np.ndarray:
    times = np.asarray(times)
    if times.ndim != 1:
        raise TrialError(f"{path}: timestamps must be a 1-D array, got shape {times.shape}")
    if times.dtype.kind not in "iuf":
        raise TrialError(f"{path}: timestamps must be real numbers, got dtype {times.dtype}")
    times = times.astype(np.float64)
    bad = np.flatnonzero(~np.isfinite(times))
    if len(bad):
        raise TrialError(f"{path}: timestamp at index {bad[0]} is not a finite number ({times[bad[0]]})")
    step = np.diff(times)
    bad = np.flatnonzero(step <= 0 if strictly else step < 0)
    if len(bad):
        i = int(bad[0]) + 1
        raise TrialError(f"{path}: timestamps are not {'strictly ' if strictly else ''}increasing at index {i} "
                         f"({times[i - 1]!r} then {times[i]!r})")
    return times


def check_values(values: np.ndarray, path: Path, rows: int, width: int | None = None,
                 allow_nan: bool = False) -> np.ndarray:
    values = np.asarray(values)
    if values.dtype.kind not in "iufb":
        raise TrialError(f"{path}: expected real numbers, got dtype {values.dtype}")
    if values.ndim == 0:
        raise TrialError(f"{path}: expected {rows} rows, got a single value")
    if values.ndim == 1 and width is not None and width > 1:
        raise TrialError(f"{path}: expected shape ({rows}, {width}), got {values.shape}")
    if values.shape[0] != rows:
        raise TrialError(f"{path}: has {values.shape[0]} rows but its timestamps have {rows} "
                         f"(shape mismatch)")
    if width is not None and values.ndim > 1 and values.shape[1] != width:
        raise TrialError(f"{path}: expected {width} columns, got shape {values.shape}")
    values = values.astype(np.float64)
    if not allow_nan:
        bad = np.argwhere(~np.isfinite(values))
        if len(bad):
            raise TrialError(f"{path}: NaN or infinite reading at index {tuple(int(v) for v in bad[0])}")
    return values


def read_trial(path: str | Path, allow_nan: bool = False) -> Trial:
    """Read a native trial folder; raise :class:`TrialError` naming the file and index on bad data."""
    folder = Path(path)
    if not folder.is_dir():
        raise TrialError(f"{folder}: not a trial folder (does not exist or is not a directory)")
    times = check_times(_load_npy(folder, VIDEO_TIMES, required=True), folder / VIDEO_TIMES)
    m = len(times)
    if m == 0:
        raise TrialError(f"{folder / VIDEO_TIMES}: the trial has no frames")

    frames = None
    if (folder / VIDEO).exists():
        frames = FrameSource.from_video(folder / VIDEO)
        if len(frames) != m:
            raise TrialError(f"{folder / VIDEO}: has {len(frames)} frames but {VIDEO_TIMES} has {m} timestamps")
        frames = FrameSource.from_video(folder / VIDEO, count=m)

    streams: dict[str, Stream] = {}
    joint_names: tuple[str, ...] = ()
    names = _load_npy(folder, "joint_names.npy")
    joint_ts = _load_npy(folder, "joint_state_ts.npy")
    if joint_ts is not None:
        joint_ts = check_times(joint_ts, folder / "joint_state_ts.npy", strictly=False)
        if names is None:
            raise TrialError(f"{folder / 'joint_names.npy'}: required when joint_state_ts.npy is present")
        joint_names = _names(names, folder / "joint_names.npy")
        for key, file in ((JOINT_POSITIONS, "joint_positions.npy"), (JOINT_VELOCITIES, "joint_velocities.npy"),
                          (JOINT_EFFORTS, "joint_efforts.npy")):
            arr = _load_npy(folder, file, required=key == JOINT_POSITIONS)
            if arr is not None:
                arr = check_values(arr, folder / file, len(joint_ts), len(joint_names), allow_nan)
                streams[key] = Stream(joint_ts, arr, joint_names)

    wrench_ts = _load_npy(folder, "wrench_ts.npy")
    if wrench_ts is not None:
        wrench_ts = check_times(wrench_ts, folder / "wrench_ts.npy", strictly=False)
        wrench = check_values(_load_npy(folder, "wrench.npy", required=True), folder / "wrench.npy",
                              len(wrench_ts), 6, allow_nan)
        streams[WRENCH] = Stream(wrench_ts, wrench, WRENCH_AXES)

    for key, file, width in ((GRIPPER, "gripper.npy", None), (TACTILE, "tactile.npy", None)):
        arr = _load_npy(folder, file)
        if arr is not None:
            arr = check_values(arr, folder / file, m, width, allow_nan)
            streams[key] = Stream(times, arr)

    def per_frame_int(file: str) -> np.ndarray | None:
        arr = _load_npy(folder, file)
        if arr is None:
            return None
        arr = np.asarray(arr).reshape(-1) if np.asarray(arr).ndim > 1 and np.asarray(arr).shape[1] == 1 else arr
        if arr.ndim != 1 or len(arr) != m:
            raise TrialError(f"{folder / file}: expected shape ({m},) (one value per frame), got {arr.shape}")
        if not np.issubdtype(arr.dtype, np.number):
            raise TrialError(f"{folder / file}: expected integer ids, got dtype {arr.dtype}")
        if np.issubdtype(arr.dtype, np.floating):
            bad = np.flatnonzero(~np.isfinite(arr))
            if len(bad):
                raise TrialError(f"{folder / file}: NaN at index {bad[0]}")
        return arr.astype(np.int64)

    actions = per_frame_int("robot_actions.npy")
    human = per_frame_int("human_activity.npy")

    camera_poses = _load_npy(folder, "camera_matrix.npy")
    if camera_poses is not None and camera_poses.shape != (m, 4, 4):
        raise TrialError(f"{folder / 'camera_matrix.npy'}: expected shape ({m}, 4, 4), got {camera_poses.shape}")
    if camera_poses is not None:
        bad = np.argwhere(~np.isfinite(camera_poses))
        if len(bad):
            raise TrialError(f"{folder / 'camera_matrix.npy'}: NaN at index {tuple(int(v) for v in bad[0])}")
    camera_info = _load_json(folder / "camera_info.json")
    if camera_info is not None and not isinstance(camera_info, dict):
        raise TrialError(f"{folder / 'camera_info.json'}: expected an object with K, width, height")

    object_boxes: dict[str, np.ndarray] = {}
    boxes = _load_json(folder / "object_boxes.json")
    if boxes is not None:
        if not isinstance(boxes, dict):
            raise TrialError(f"{folder / 'object_boxes.json'}: expected {{object name: [box per frame]}}")
        for name, per_frame in boxes.items():
            try:
                arr = np.array([[np.nan] * 4 if b is None else b for b in per_frame], dtype=np.float64)
            except (TypeError, ValueError):
                raise TrialError(f"{folder / 'object_boxes.json'}: object {name!r}: boxes must be "
                                 f"[x0, y0, x1, y1] or null per frame") from None
            if arr.shape != (m, 4):
                raise TrialError(f"{folder / 'object_boxes.json'}: object {name!r} has shape {arr.shape}, "
                                 f"expected ({m}, 4)")
            object_boxes[str(name)] = arr

    info = _load_json(folder / "task_info.json") or {}
    if not isinstance(info, dict):
        raise TrialError(f"{folder / 'task_info.json'}: expected an object")
    labels = _read_labels(folder, m)
    return Trial(name=folder.name, frame_times=times, frames=frames, streams=streams, joint_names=joint_names,
                 actions=actions, human_actions=human, camera_poses=camera_poses, camera_info=camera_info,
                 object_boxes=object_boxes, labels=labels, task=info.get("task"), robot=info.get("robot"),
                 path=folder)


def _read_labels(folder: Path, n_frames: int) -> Labels:
    label_dir = folder / "labels"
    candidates = [label_dir / f"{folder.name}.json"] + sorted(label_dir.glob("*.json")) if label_dir.is_dir() else []
    for path in candidates:
        if path.exists():
            data = _load_json(path)
            if not isinstance(data, dict):
                raise TrialError(f"{path}: expected an object such as {{\"outcome\": 0}}")
            outcome = data.get("outcome")
            if outcome is not None and not isinstance(outcome, int):
                raise TrialError(f"{path}: 'outcome' must be an integer, got {outcome!r}")
            anomalies = []
            ranges = data.get("anomalies") or []
            if not isinstance(ranges, list):
                raise TrialError(f"{path}: 'anomalies' must be a list of [start_frame, end_frame]")
            for i, rng in enumerate(ranges):
                if (not isinstance(rng, (list, tuple)) or len(rng) != 2
                        or not all(isinstance(v, int) for v in rng) or rng[0] > rng[1]):
                    raise TrialError(f"{path}: anomalies[{i}] must be [start_frame, end_frame] with start <= end")
                if rng[0] < 0 or rng[1] >= n_frames:
                    raise TrialError(f"{path}: anomalies[{i}] = {rng} is outside the trial's {n_frames} frames")
                anomalies.append((int(rng[0]), int(rng[1])))
            extra = {k: v for k, v in data.items() if k not in ("outcome", "outcome_name", "anomalies")}
            return Labels(outcome=outcome, outcome_name=data.get("outcome_name"), anomalies=anomalies, extra=extra)
    return Labels()


def write_trial(trial: Trial, folder: str | Path, video_fps: float | None = None,
                frames: np.ndarray | None = None, replace: bool = False,
                extra_files: Mapping[str, str] | None = None) -> Path:
    """Write a trial in the native layout. ``frames`` (M, H, W, 3) RGB overrides ``trial.frames``.

    The folder is written whole under a temporary name beside ``folder`` and
    renamed into place (:func:`taskmon.atomic.atomic_folder`), so an
    interrupted or disk-full write leaves no half trial. An existing
    non-empty ``folder`` is refused unless ``replace``, which replaces it
    whole (no file of the old trial remains). ``extra_files`` (file name ->
    text) are written into the same folder, e.g. an imported bag's
    ``source.json``.
    """
    out = Path(folder)
    with atomic_folder(out, replace=replace) as tmp:
        _write_trial_files(trial, tmp, out, video_fps, frames)
        for name, text in (extra_files or {}).items():
            (tmp / name).write_text(text, encoding="utf-8")
    return out


def _write_video(path: Path, source: np.ndarray | FrameSource, m: int, fps: float, shown_as: Path) -> None:
    import cv2

    first = np.asarray(source[0])
    h, w = first.shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
    if not writer.isOpened():
        raise TrialError(f"{shown_as}: OpenCV cannot write mp4 video here")
    for i in range(m):
        writer.write(cv2.cvtColor(np.ascontiguousarray(source[i], dtype=np.uint8), cv2.COLOR_RGB2BGR))
    writer.release()
    check_video_written(path, m, shown_as)


def check_video_written(path: Path, frames: int, shown_as: Path | None = None) -> None:
    """OpenCV's writer reports no write error (a full disk): the finished mp4 must be whole.

    An mp4 is a chain of boxes (4-byte size, 4-byte type); OpenCV writes the
    index box ``moov`` last, so a file cut short lacks it or ends inside a
    box. ``frames`` is the count written, for the message; ``shown_as`` the
    final path to name when ``path`` is a temporary one.
    """
    size = path.stat().st_size if path.exists() else 0
    types: list[bytes] = []
    at = 0
    with open(path if size else os.devnull, "rb") as handle:
        while at + 8 <= size:
            handle.seek(at)
            header = handle.read(16)
            box, kind = int.from_bytes(header[:4], "big"), header[4:8]
            if box == 1 and len(header) >= 16:  # 64-bit size
                box = int.from_bytes(header[8:16], "big")
            elif box == 0:  # the last box, up to the end of the file
                box = size - at
            if box < 8:
                break
            types.append(kind)
            at += box
        whole = at == size and b"moov" in types and b"mdat" in types
    if not whole:
        raise TaskmonError(f"{shown_as or path}: the video writer could not write all {frames} frames "
                           f"(disk full or file size limit?); nothing was written at this path")


def _write_trial_files(trial: Trial, out: Path, final: Path, video_fps: float | None,
                       frames: np.ndarray | None) -> None:
    """Write the native files of ``trial`` into the temporary folder ``out`` that becomes ``final``."""
    name = final.name
    m = trial.n_frames
    np.save(out / VIDEO_TIMES, trial.frame_times.astype(np.float64))
    source = frames if frames is not None else trial.frames
    if source is not None:
        fps = video_fps or (trial.fps if np.isfinite(trial.fps) else 30.0)
        _write_video(out / VIDEO, source, m, fps, final / VIDEO)
    if JOINT_POSITIONS in trial.streams:
        joints = trial.streams[JOINT_POSITIONS]
        np.save(out / "joint_names.npy", np.array(trial.joint_names or joints.names, dtype=str))
        np.save(out / "joint_state_ts.npy", joints.times)
        np.save(out / "joint_positions.npy", joints.values)
        np.save(out / "joint_pos_resampled.npy", trial.per_frame(JOINT_POSITIONS))
        for key, file in ((JOINT_VELOCITIES, "joint_velocities.npy"), (JOINT_EFFORTS, "joint_efforts.npy")):
            if key in trial.streams:
                np.save(out / file, trial.streams[key].values)
    if WRENCH in trial.streams:
        np.save(out / "wrench_ts.npy", trial.streams[WRENCH].times)
        np.save(out / "wrench.npy", trial.streams[WRENCH].values)
        np.save(out / "wrench_resampled.npy", trial.per_frame(WRENCH))
    if GRIPPER in trial.streams:
        np.save(out / "gripper.npy", trial.per_frame(GRIPPER)[:, 0])
    if TACTILE in trial.streams:
        np.save(out / "tactile.npy", trial.per_frame(TACTILE))
    if trial.actions is not None:
        np.save(out / "robot_actions.npy", np.asarray(trial.actions, dtype=np.int64))
    if trial.human_actions is not None:
        np.save(out / "human_activity.npy", np.asarray(trial.human_actions, dtype=np.int64))
    if trial.camera_poses is not None:
        np.save(out / "camera_matrix.npy", np.asarray(trial.camera_poses, dtype=np.float64))
    if trial.camera_info is not None:
        (out / "camera_info.json").write_text(json.dumps(trial.camera_info, indent=1))
    if trial.object_boxes:
        boxes = {obj: [None if not np.all(np.isfinite(b)) else [float(v) for v in b] for b in arr]
                 for obj, arr in trial.object_boxes.items()}
        (out / "object_boxes.json").write_text(json.dumps(boxes))
    (out / "task_info.json").write_text(json.dumps({"task": trial.task, "robot": trial.robot}))
    labels: dict = {}
    if trial.labels.outcome is not None:
        labels["outcome"] = int(trial.labels.outcome)
    if trial.labels.outcome_name is not None:
        labels["outcome_name"] = trial.labels.outcome_name
    if trial.labels.anomalies:
        labels["anomalies"] = [[int(s), int(e)] for s, e in trial.labels.anomalies]
    labels.update(trial.labels.extra)
    if labels:
        (out / "labels").mkdir(exist_ok=True)
        (out / "labels" / f"{name}.json").write_text(json.dumps(labels, indent=1))
