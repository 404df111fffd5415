"""The detector plugin contract, the one frame loop, and plugin discovery."""

from taskmon.detectors.contract import Detector, replay
from taskmon.detectors.discovery import build_detectors, detector_class, installed_detectors
from taskmon.detectors.frames import FrameContext, FrameLoop, replay_trial
from taskmon.detectors.score import (
           DEFAULT_TARGET_FPR,
           Calibration,
           DetectorScore,
           Score,
           ScoreDetails,
           Threshold,
)

__all__ = ["DEFAULT_TARGET_FPR", "Calibration", "Detector", "DetectorScore", "FrameContext", "FrameLoop", "Score",
           "ScoreDetails", "Threshold", "build_detectors", "detector_class", "installed_detectors", "replay", "replay_trial"]
