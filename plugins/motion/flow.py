"""Dense optical flow between consecutive frames, and the thesis' encoding for learning.

Direction: backward flow ``flow(I_t, I_{t-1})`` as in the thesis, i.e. for a
pixel x of frame t, ``I_{t-1}(x + flow(x)) ~ I_t(x)``. Frames are converted
to grey and histogram-equalised first (thesis), optionally downscaled to a
working width so the flow fits the online budget.

Methods: OpenCV DIS (default; preset ultrafast / fast / medium), Farneback,
and TV-L1 when ``cv2.optflow`` exists (opencv-contrib, extra ``tvl1``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from taskmon.errors import TaskmonError

CLAMP_PX = 15.0
DIS_PRESETS = {"ultrafast": 0, "fast": 1, "medium": 2}


@dataclass
class FlowConfig:
    method: str = "dis"
    preset: str = "fast"
    equalize: bool = True
    width: int = 320  # working width; frames wider than this are downscaled (0 = native)
    # DIS pyramid level the flow stops at: the presets stop at 2 (a quarter of the resolution), which
    # misses small moving objects (a falling book); 1 costs about 3x more and sees them. -1: the preset's.
    finest_scale: int = 1

    @classmethod
    def from_mapping(cls, config: Mapping[str, Any]) -> FlowConfig:
        known = {k: config[k] for k in ("method", "preset", "equalize", "width", "finest_scale") if k in config}
        out = cls(**known)
        if out.method not in ("dis", "farneback", "tvl1"):
            raise TaskmonError(f"features.flow.method: unknown flow method {out.method!r} (dis, farneback, tvl1)")
        if out.method == "dis" and out.preset not in DIS_PRESETS:
            raise TaskmonError(f"features.flow.preset: unknown DIS preset {out.preset!r} "
                               f"({', '.join(DIS_PRESETS)})")
        if out.method == "tvl1" and not tvl1_available():
            raise TaskmonError("features.flow.method: tvl1 needs cv2.optflow, which only the contrib build of "
                               "OpenCV has: pip uninstall -y opencv-python-headless && pip install "
                               "opencv-contrib-python-headless (both provide the cv2 package)")
        return out


def tvl1_available() -> bool:
    return hasattr(cv2, "optflow") and hasattr(cv2.optflow, "DualTVL1OpticalFlow_create")


def prepare(frame: np.ndarray, config: FlowConfig) -> np.ndarray:
    """Grey, equalised, at the working resolution."""
    grey = cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY) if frame.ndim == 3 else frame
    if config.width and grey.shape[1] > config.width:
        h = int(round(grey.shape[0] * config.width / grey.shape[1]))
        grey = cv2.resize(grey, (config.width, h), interpolation=cv2.INTER_AREA)
    if config.equalize:
        grey = cv2.equalizeHist(grey)
    return np.ascontiguousarray(grey)


class FlowEngine:
    """One flow method, built once (DIS and TV-L1 objects are reusable)."""

    def __init__(self, config: FlowConfig) -> None:
        self.config = config
        self._impl: Any = None
        if config.method == "dis":
            self._impl = cv2.DISOpticalFlow_create(DIS_PRESETS[config.preset])
            if config.finest_scale >= 0:
                self._impl.setFinestScale(int(config.finest_scale))
        elif config.method == "tvl1":
            self._impl = cv2.optflow.DualTVL1OpticalFlow_create()

    def __call__(self, current: np.ndarray, previous: np.ndarray) -> np.ndarray:
        """Backward flow (H, W, 2) float32 from prepared grey frames: flow(I_t, I_{t-1})."""
        if self.config.method == "farneback":
            return cv2.calcOpticalFlowFarneback(current, previous, None, 0.5, 3, 15, 3, 5, 1.2, 0)
        return self._impl.calc(current, previous, None)


def encode(flow: np.ndarray, clamp: float = CLAMP_PX) -> np.ndarray:
    """Thesis encoding: clamp each component to [-clamp, clamp] px and map linearly to [0, 1] (0.5 = still)."""
    return (np.clip(flow, -clamp, clamp) / (2 * clamp) + 0.5).astype(np.float32)


def decode(encoded: np.ndarray, clamp: float = CLAMP_PX) -> np.ndarray:
    return ((np.asarray(encoded, dtype=np.float32) - 0.5) * 2 * clamp).astype(np.float32)


def to_network_input(flow: np.ndarray, size: int = 64, clamp: float = CLAMP_PX) -> np.ndarray:
    """(2, size, size) network input: centre crop to square, resize, encode, shift to [-0.5, 0.5].

    Flow values stay in working-resolution pixels (the image is resized, not
    the displacements), so the +-15 px clamp keeps its meaning.
    """
    h, w = flow.shape[:2]
    side = min(h, w)
    y0, x0 = (h - side) // 2, (w - side) // 2
    crop = flow[y0:y0 + side, x0:x0 + side]
    small = cv2.resize(crop, (size, size), interpolation=cv2.INTER_AREA)
    return (encode(small, clamp) - 0.5).transpose(2, 0, 1).copy()
