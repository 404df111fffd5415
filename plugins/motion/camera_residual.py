"""e_c: does the image move the way the camera's own motion says it should? (thesis section 4.3.1)

e_c = |tx - tx'| + |ty - ty'|, with (tx, ty) the registered translation
between consecutive frames (robot body masked out) and (tx', ty') the one
expected from the camera motion given by the kinematics. A push against
the robot, a camera knocked or occluded, or a large object sweeping the
view all break the agreement. Kinematic: under ``binary_threshold`` fusion
an alarm of this detector alone makes the fused score 1 (Eq. 4.9).
"""

from __future__ import annotations

from typing import ClassVar

from pydantic import Field

from taskmon.detectors.config import DetectorConfig
from taskmon.detectors.contract import Detector, FrameContext, Score


class CameraResidualConfig(DetectorConfig):
    """Settings of the ``camera_residual`` detector."""

    min_confidence: float = Field(default=0.0, ge=0.0, description=(
        "Registration confidence below which the observed image motion is unreliable (no opinion)."))


class CameraResidualDetector(Detector):
    name: ClassVar[str] = "camera_residual"
    version: ClassVar[str] = "1"
    modalities: ClassVar[tuple[str, ...]] = ("video", "joints")
    features: ClassVar[tuple[str, ...]] = ("registration", "expected_camera_motion")
    kinematic: ClassVar[bool] = True
    per_action_thresholds: ClassVar[bool] = False
    config_model: ClassVar[type[DetectorConfig]] = CameraResidualConfig
    config: CameraResidualConfig

    def score_frame(self, context: FrameContext) -> Score | None:
        observed = context.features.get("registration")
        expected = context.features.get("expected_camera_motion")
        if observed is None or expected is None:
            return None
        if observed.confidence < self.config.min_confidence:
            return None
        dx, dy = observed.tx - expected.tx, observed.ty - expected.ty
        value = abs(dx) + abs(dy)
        action = context.action.name or "the current action"
        return Score(value=float(value),
                     evidence=(f"the image moved ({observed.tx:+.1f}, {observed.ty:+.1f}) px but the camera motion "
                               f"explains ({expected.tx:+.1f}, {expected.ty:+.1f}) px during {action}"),
                     details={"observed": [observed.tx, observed.ty], "expected": [expected.tx, expected.ty],
                              "confidence": observed.confidence})
