"""The detector plugin contract and plugin discovery."""

from taskmon.detectors.contract import (
    Calibration,
    Detector,
    DetectorScore,
    FrameContext,
    Score,
    Threshold,
    replay,
)
from taskmon.detectors.discovery import build_detectors, detector_class, installed_detectors

__all__ = ["Calibration", "Detector", "DetectorScore", "FrameContext", "Score", "Threshold", "build_detectors",
           "detector_class", "installed_detectors", "replay"]
