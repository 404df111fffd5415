"""From a trial to model inputs: downscale, crop per action, resize, then stack a clip.

A :class:`PreparedTrial` holds every frame of a trial already cropped and
resized to the model's input size (uint8), plus the per-frame sensor rows;
a clip is then a cheap index into it, so that training can draw a fresh
sample every epoch without decoding video again. The monitor builds the
same object from the frames it buffered while the trial ran, through the
same :func:`prepare_frames`, so offline evaluation and online verdicts see
identical pixels.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
import torch
from taskmon_plugins.video.rois import buffer_scale, crop_boxes, crop_resize, downscale

from taskmon.errors import TrialError
from taskmon.task.model import BoxROI, ObjectROI
from taskmon.trial.trial import GRIPPER, TACTILE, WRENCH, Trial

#: Sensor streams a clip can carry beside the video, with their trial stream names.
SENSOR_STREAMS = {"wrench": WRENCH, "gripper": GRIPPER, "tactile": TACTILE}
#: Optical flow is clipped at this many pixels (at the input size) and scaled to [-1, 1].
FLOW_BOUND = 8.0


@dataclass
class PreparedTrial:
    """A trial reduced to what the classifier reads."""

    name: str
    frames: np.ndarray  # (M, S, S, 3) uint8 crops at the input size
    actions: np.ndarray | None  # (M,) action id per frame
    boxes: np.ndarray  # (M, 4) crop box per frame, in the downscaled frame's pixels
    sensors: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (M, D) float32
    outcome: int | None = None
    onset: int | None = None  # first failed frame, when labelled
    flow: np.ndarray | None = None  # (M, S, S, 2) float16, computed on demand

    @property
    def n_frames(self) -> int:
        return len(self.frames)


def prepare_frames(frames: Sequence[np.ndarray], actions: np.ndarray | None,
                   rois: Mapping[int, Sequence[BoxROI | ObjectROI]], object_boxes: Mapping[str, np.ndarray],
                   size: int, max_side: int, crop: bool, source_width: int | None = None
                   ) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Downscale every frame, crop it with its action's ROI box, resize to ``size``.

    ``frames`` are full-resolution RGB images (or already downscaled by the
    monitor's buffer, in which case ``max_side`` makes the second downscale a
    no-op; ``source_width`` then gives the width the object boxes were
    measured in). Returns the crops, the boxes and the downscaled frames (the
    report's contact sheet draws the boxes on them).
    """
    if len(frames) == 0:
        raise TrialError("no frames to prepare for the video classifier")
    first = np.asarray(frames[0])
    scale = buffer_scale(first.shape[1], first.shape[0], max_side)
    small = [downscale(np.asarray(f), scale) for f in frames]
    h, w = small[0].shape[:2]
    box_scale = w / float(source_width or first.shape[1])
    if crop:
        boxes = crop_boxes(actions, len(small), rois, object_boxes, w, h, box_scale)
    else:
        boxes = np.tile(np.array([0, 0, w, h], dtype=np.int64), (len(small), 1))
    crops = np.stack([crop_resize(f, b, size) for f, b in zip(small, boxes)])
    return crops, boxes, small


def sensor_rows(trial: Trial, names: Sequence[str]) -> dict[str, np.ndarray]:
    """Per-frame sensor readings (latest at or before each frame), NaN replaced by 0."""
    out = {}
    for name in names:
        stream = SENSOR_STREAMS.get(name)
        if stream is None:
            continue
        values = trial.per_frame(stream)
        if values is None:
            raise TrialError(f"trial {trial.name!r}: the video classifier's {name!r} branch needs a "
                             f"{stream!r} stream, which this trial lacks")
        out[name] = np.nan_to_num(np.asarray(values, dtype=np.float32), nan=0.0)
    return out


def failure_onset(trial: Trial) -> int | None:
    """First failed frame: the earliest labelled anomaly, when the labels have frame ranges."""
    if trial.labels.anomalies:
        return int(min(s for s, _ in trial.labels.anomalies))
    onset = trial.labels.extra.get("onset_frame") if isinstance(trial.labels.extra, dict) else None
    return int(onset) if onset is not None else None


def prepare_trial(trial: Trial, rois: Mapping[int, Sequence[BoxROI | ObjectROI]], size: int, max_side: int,
                  crop: bool, sensors: Sequence[str] = ()) -> PreparedTrial:
    """Decode and prepare a recorded trial (offline: fit, calibrate, evaluate)."""
    if trial.frames is None:
        raise TrialError(f"trial {trial.name!r} has no video: the video classifier cannot use it")
    n = min(len(trial.frames), trial.n_frames)
    actions = None if trial.actions is None else np.asarray(trial.actions[:n])
    frames = [trial.frames[i] for i in range(n)]
    boxes_in = {k: np.asarray(v)[:n] for k, v in trial.object_boxes.items()}
    crops, boxes, _ = prepare_frames(frames, actions, rois, boxes_in, size, max_side, crop)
    rows = {k: v[:n] for k, v in sensor_rows(trial, sensors).items()}
    return PreparedTrial(trial.name, crops, actions, boxes, rows, trial.labels.outcome, failure_onset(trial))


def compute_flow(prepared: PreparedTrial) -> np.ndarray:
    """Dense optical flow from frame i-1 to frame i at the input size; zero at frame 0.

    Frame 0 has no predecessor: its flow is zero (the reference code filled
    it with +15 px, a defect not to repeat).
    """
    if prepared.flow is not None:
        return prepared.flow
    grey = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in prepared.frames]
    h, w = grey[0].shape
    flow = np.zeros((len(grey), h, w, 2), dtype=np.float16)
    for i in range(1, len(grey)):
        f = cv2.calcOpticalFlowFarneback(grey[i - 1], grey[i], None, 0.5, 2, 9, 2, 5, 1.1, 0)
        flow[i] = np.clip(f / FLOW_BOUND, -1.0, 1.0)
    prepared.flow = flow
    return flow


@dataclass
class SensorNorm:
    """Per-channel z-scoring with training-set statistics (thesis 5.2: wrench z-scored)."""

    mean: dict[str, np.ndarray] = field(default_factory=dict)
    std: dict[str, np.ndarray] = field(default_factory=dict)

    @classmethod
    def fit(cls, prepared: Sequence[PreparedTrial], names: Sequence[str]) -> SensorNorm:
        norm = cls()
        for name in names:
            rows = [p.sensors[name] for p in prepared if name in p.sensors]
            if not rows:
                continue
            values = np.concatenate(rows)
            norm.mean[name] = values.mean(axis=0).astype(np.float32)
            norm.std[name] = np.maximum(values.std(axis=0), 1e-6).astype(np.float32)
        return norm

    def apply(self, name: str, values: np.ndarray) -> np.ndarray:
        if name not in self.mean:
            return values
        return (values - self.mean[name]) / self.std[name]


def clip_inputs(prepared: PreparedTrial, indices: np.ndarray, streams: Sequence[str],
                norm: SensorNorm | None = None) -> dict[str, torch.Tensor]:
    """Model inputs of one clip, without batch axis: rgb (3,T,S,S) in [-1, 1], flow (2,T,S,S), sensors (D,T)."""
    indices = np.asarray(indices, dtype=np.int64)
    out: dict[str, torch.Tensor] = {}
    for stream in streams:
        if stream == "rgb":
            rgb = prepared.frames[indices].astype(np.float32) / 127.5 - 1.0
            out["rgb"] = torch.from_numpy(np.ascontiguousarray(rgb.transpose(3, 0, 1, 2)))
        elif stream == "flow":
            flow = compute_flow(prepared)[indices].astype(np.float32)
            out["flow"] = torch.from_numpy(np.ascontiguousarray(flow.transpose(3, 0, 1, 2)))
        else:
            if stream not in prepared.sensors:
                raise TrialError(f"trial {prepared.name!r}: no {stream!r} readings for the video classifier")
            values = prepared.sensors[stream][indices]
            if norm is not None:
                values = norm.apply(stream, values)
            out[stream] = torch.from_numpy(np.ascontiguousarray(values.T.astype(np.float32)))
    return out


def stack_inputs(items: Sequence[Mapping[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    return {k: torch.stack([it[k] for it in items]) for k in items[0]}
