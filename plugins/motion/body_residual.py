"""e_b: does the robot's body move in the image the way its joints say? (thesis section 4.3.2)

e_b = |med(of_x^J) - med(of_x)| + |med(of_y^J) - med(of_y)| over the body
mask, with of^J the body flow expected from the kinematics (URDF projected
at consecutive joint positions, or flow of the rendered body) and of the
observed flow. Medians make it robust to the mask's edges. A blocked or
pushed arm, or something in front of the body, raises it. Kinematic.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field

from taskmon.detectors.config import DetectorConfig
from taskmon.detectors.contract import Detector, FrameContext, Score


class BodyResidualConfig(DetectorConfig):
    """Settings of the ``body_residual`` detector."""

    min_pixels: int = Field(default=50, ge=0, description="Fewest body pixels (after erosion) to give an opinion.")
    erode_px: int = Field(default=2, ge=0, description=(
        "Erode the body mask by this many pixels: its dilated rim holds background flow."))


class BodyResidualDetector(Detector):
    name: ClassVar[str] = "body_residual"
    version: ClassVar[str] = "1"
    modalities: ClassVar[tuple[str, ...]] = ("video", "joints")
    features: ClassVar[tuple[str, ...]] = ("flow", "body")
    kinematic: ClassVar[bool] = True
    per_action_thresholds: ClassVar[bool] = False
    config_model: ClassVar[type[DetectorConfig]] = BodyResidualConfig
    config: BodyResidualConfig

    def score_frame(self, context: FrameContext) -> Score | None:
        frame = context.features.get("flow")
        body = context.features.get("body")
        if frame is None or frame.flow is None or body is None or body.flow is None:
            return None
        if body.mask.shape != frame.flow.shape[:2]:
            return None
        mask = body.mask
        erode = self.config.erode_px
        if erode > 0:  # the dilated mask's rim holds background flow; keep the body's interior
            import cv2

            kernel = np.ones((2 * erode + 1, 2 * erode + 1), np.uint8)
            mask = cv2.erode(mask.astype(np.uint8), kernel).astype(bool)
        if int(mask.sum()) < self.config.min_pixels:
            return None
        observed = np.median(frame.flow[mask], axis=0)
        expected = np.median(body.flow[mask], axis=0)
        value = float(np.abs(observed - expected).sum())
        action = context.action.name or "the current action"
        return Score(value=value,
                     evidence=(f"the robot body moved ({-observed[0]:+.1f}, {-observed[1]:+.1f}) px, its joints "
                               f"say ({-expected[0]:+.1f}, {-expected[1]:+.1f}) px during {action}"),
                     details={"observed": (-observed).tolist(), "expected": (-expected).tolist(),
                              "pixels": int(mask.sum())})
