"""The Bookshelf dataset layout (thesis ch. 4 and Table A.2).

One folder per trial::

    rgb/frame_0000.jpg ...        M RGB frames (any image names; sorted)
    rendered_body/...             M images of the robot body rendered from the camera (optional)
    joint_names.npy               (K,)
    joint_state_positions.npy     (M, K) resampled at the frame times
    joint_state_velocities.npy    (M, K) optional, likewise joint_state_efforts.npy
    camera_matrix.npy             (M, 4, 4) camera pose in the robot base frame (optional)
    wrench.npy                    (M, 6) optional
    annotation.json               {"Anomalies": [[start, end], ...]} inclusive frame ranges
                                  (annotation_info.json with an "outcome" is read as well)
    timestamps.npy                (M,) seconds, optional

The dataset has no frame timestamps: everything was resampled to 10 Hz
(thesis section 4.2), so frame i is at i / 10 s unless ``timestamps.npy``
gives the times. A trial with an annotation and no anomaly ranges is
nominal (outcome 0); with ranges its outcome stays unknown (the ranges are
the ground truth) unless the annotation names one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from taskmon.errors import TrialError
from taskmon.trial.layout import Layout, register_layout
from taskmon.trial.native import _load_json, _load_npy, _names, check_times, check_values
from taskmon.trial.trial import (
    JOINT_EFFORTS,
    JOINT_POSITIONS,
    JOINT_VELOCITIES,
    WRENCH,
    WRENCH_AXES,
    FrameSource,
    Labels,
    Stream,
    Trial,
)

FPS = 10.0
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
NOMINAL_NAMES = ("nominal", "success", "normal")


def _images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def is_bookshelf_trial(path: Path) -> bool:
    path = Path(path)
    return (path / "rgb").is_dir() and any((path / name).exists() for name in (
        "annotation.json", "annotation_info.json", "joint_state_positions.npy", "camera_matrix.npy"))


def _labels(folder: Path, m: int) -> Labels:
    for name in ("annotation.json", "annotation_info.json"):
        path = folder / name
        data = _load_json(path)
        if data is None:
            continue
        if not isinstance(data, dict):
            raise TrialError(f"{path}: expected an object such as {{\"Anomalies\": [[start, end], ...]}}")
        lowered = {str(k).lower(): v for k, v in data.items()}
        ranges = lowered.get("anomalies") or []
        if not isinstance(ranges, list):
            raise TrialError(f"{path}: 'Anomalies' must be a list of [start_frame, end_frame]")
        anomalies = []
        for i, rng in enumerate(ranges):
            if (not isinstance(rng, (list, tuple)) or len(rng) != 2
                    or not all(isinstance(v, int) and not isinstance(v, bool) for v in rng) or rng[0] > rng[1]):
                raise TrialError(f"{path}: Anomalies[{i}] must be [start_frame, end_frame] with start <= end, "
                                 f"got {rng!r}")
            if rng[0] < 0 or rng[1] >= m:
                raise TrialError(f"{path}: Anomalies[{i}] = {list(rng)} is outside the trial's {m} frames")
            anomalies.append((int(rng[0]), int(rng[1])))
        outcome = lowered.get("outcome")
        outcome_name = None
        if isinstance(outcome, str):
            outcome_name = outcome
            outcome = 0 if outcome.lower() in NOMINAL_NAMES else None
        elif outcome is not None and (not isinstance(outcome, int) or isinstance(outcome, bool)):
            raise TrialError(f"{path}: 'outcome' must be an integer or a name, got {outcome!r}")
        if outcome is None and outcome_name is None and not anomalies:
            outcome, outcome_name = 0, "nominal"
        return Labels(outcome=outcome, outcome_name=outcome_name, anomalies=anomalies)
    return Labels()


def load_bookshelf(path: str | Path) -> Trial:
    """Load one Bookshelf trial folder; TrialError naming the file and index on bad data."""
    folder = Path(path)
    frames_paths = _images(folder / "rgb")
    m = len(frames_paths)
    if m == 0:
        raise TrialError(f"{folder / 'rgb'}: no frames (expected frame_0000.jpg ...)")
    ts = _load_npy(folder, "timestamps.npy")
    if ts is not None:
        times = check_times(ts, folder / "timestamps.npy")
        if len(times) != m:
            raise TrialError(f"{folder / 'timestamps.npy'}: has {len(times)} timestamps but rgb/ has {m} frames")
    else:
        times = np.arange(m, dtype=np.float64) / FPS
    streams: dict[str, Stream] = {}
    names = _load_npy(folder, "joint_names.npy")
    joint_names: tuple[str, ...] = ()
    positions = _load_npy(folder, "joint_state_positions.npy")
    if positions is not None:
        if names is None:
            raise TrialError(f"{folder / 'joint_names.npy'}: required when joint_state_positions.npy is present")
        joint_names = _names(np.asarray(names), folder / "joint_names.npy")
        for key, file in ((JOINT_POSITIONS, "joint_state_positions.npy"),
                          (JOINT_VELOCITIES, "joint_state_velocities.npy"),
                          (JOINT_EFFORTS, "joint_state_efforts.npy")):
            arr = positions if key == JOINT_POSITIONS else _load_npy(folder, file)
            if arr is not None:
                streams[key] = Stream(times, check_values(arr, folder / file, m, len(joint_names)), joint_names)
    wrench = _load_npy(folder, "wrench.npy")
    if wrench is not None:
        streams[WRENCH] = Stream(times, check_values(wrench, folder / "wrench.npy", m, 6), WRENCH_AXES)
    poses = _load_npy(folder, "camera_matrix.npy")
    if poses is not None:
        poses = np.asarray(poses)
        if poses.shape != (m, 4, 4) or not np.issubdtype(poses.dtype, np.number):
            raise TrialError(f"{folder / 'camera_matrix.npy'}: expected shape ({m}, 4, 4) (one pose per frame), "
                             f"got {poses.shape}")
        bad = np.argwhere(~np.isfinite(poses))
        if len(bad):
            raise TrialError(f"{folder / 'camera_matrix.npy'}: NaN at index {tuple(int(v) for v in bad[0])}")
        poses = poses.astype(np.float64)
    rendered = None
    if (folder / "rendered_body").is_dir():
        body = _images(folder / "rendered_body")
        if len(body) != m:
            raise TrialError(f"{folder / 'rendered_body'}: has {len(body)} images but rgb/ has {m} frames")
        rendered = FrameSource.from_images(body)
    return Trial(name=folder.name, frame_times=times, frames=FrameSource.from_images(frames_paths), streams=streams,
                 joint_names=joint_names, camera_poses=poses, rendered_body=rendered, labels=_labels(folder, m),
                 task="bookshelf_place", robot="hsr", path=folder)


register_layout(Layout("bookshelf", is_bookshelf_trial, load_bookshelf))
