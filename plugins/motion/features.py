"""The motion features, shared through the feature cache.

``flow``                    :class:`FlowFrame` — backward dense flow flow(I_t, I_{t-1}) at the working size.
``registration``            :class:`~.similarity.Similarity` t-1 -> t, body masked (Fourier-Mellin or flow fit).
``expected_camera_motion``  :class:`~.similarity.Similarity` t-1 -> t a static scene at depth Z would show.
``body``                    :class:`BodyFrame` — robot body mask at t and its expected backward flow.

All four work at one working size: the frame downscaled to ``width`` (320
by default; configure the same ``width`` for all of them in the task's
``features:``). Each returns None on the first frame of a trial (no
previous frame) or when its inputs are missing (no URDF, no camera pose).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import cv2
import numpy as np
from pydantic import Field
from taskmon_plugins.motion.flow import DIS_PRESETS, FlowConfig, FlowEngine, prepare
from taskmon_plugins.motion.kinematics import (
    DEFAULT_DEPTH_M,
    CameraPoses,
    expected_similarity,
    intrinsics_at,
    working_size,
)
from taskmon_plugins.motion.memo import MEMO, digest
from taskmon_plugins.motion.registration import FourierMellin, from_flow
from taskmon_plugins.motion.similarity import Similarity

from taskmon.features.cache import Feature, FeatureCache
from taskmon.features.config import FeatureConfig
from taskmon.observation import Observation
from taskmon.robot.projection import body_mask, expected_body_flow
from taskmon.task.model import TaskModel

DEFAULT_WIDTH = 320


class FlowSettings(FeatureConfig):
    """Settings of the ``flow`` feature (``features: {flow: {...}}`` in the task YAML)."""

    method: Literal["dis", "farneback", "tvl1"] = Field(default=FlowConfig.method, description=(
        "DIS (OpenCV), Farneback, or TV-L1 (needs opencv-contrib)."))
    preset: Literal[tuple(DIS_PRESETS)] = Field(  # type: ignore[valid-type]
        default=FlowConfig.preset, description="DIS preset: " + ", ".join(DIS_PRESETS) + ".")
    equalize: bool = Field(default=FlowConfig.equalize, description="Equalise the grey frames' histograms first.")
    width: int = Field(default=DEFAULT_WIDTH, ge=0, description=(
        "Working width; wider frames are downscaled (0: native)."))
    finest_scale: int = Field(default=FlowConfig.finest_scale, ge=-1, description=(
        "DIS pyramid level the flow stops at (1 sees small moving objects; -1: the preset's)."))


class CameraPoseSettings(FeatureConfig):
    """Where the camera pose comes from (features that need it)."""

    pose_source: Literal["auto", "recorded", "kinematics"] = Field(default="auto", description=(
        "recorded camera poses, forward kinematics of the joints, or auto (recorded when present)."))
    joint_names: list[str] | None = Field(default=None, description=(
        "Joint names when the observations carry none."))


class BodySettings(CameraPoseSettings):
    """Settings of the ``body`` feature."""

    width: int = Field(default=DEFAULT_WIDTH, ge=0, description="Working width of the mask and flow (0: native).")
    source: Literal["auto", "urdf", "rendered"] = Field(default="auto", description=(
        "Body from the URDF at the joint positions, from rendered body images, or auto."))
    dilate_px: int = Field(default=2, ge=0, description="Dilate the body mask by this many pixels.")


class ExpectedCameraMotionSettings(CameraPoseSettings):
    """Settings of the ``expected_camera_motion`` feature."""

    width: int = Field(default=DEFAULT_WIDTH, ge=0, description="Working width (0: native).")
    depth: float = Field(default=DEFAULT_DEPTH_M, gt=0, description="Depth of the static scene, m.")
    rotation: bool = Field(default=True, description="Include the camera's rotation.")


class RegistrationSettings(FeatureConfig):
    """Settings of the ``registration`` feature."""

    method: Literal["flow", "fourier_mellin"] = Field(default="flow", description=(
        "flow: RANSAC similarity fit to the dense flow (about 1 ms); fourier_mellin (thesis; about 10 ms)."))
    mask_body: bool = Field(default=True, description="Leave the robot's body out of the registration.")
    angles: int = Field(default=360, ge=1, description="Angular resolution of fourier_mellin.")


@dataclass
class FlowFrame:
    """Flow of one frame. ``flow`` is None on a trial's first frame (no previous frame yet)."""

    grey: np.ndarray  # prepared (grey, equalised, working size) frame t
    previous_grey: np.ndarray | None
    flow: np.ndarray | None  # (H, W, 2) float32 backward flow, px at the working size
    memo: dict[str, Any] = field(default_factory=dict)  # derived quantities detectors share within the frame

    @property
    def size(self) -> tuple[int, int]:
        return self.grey.shape[1], self.grey.shape[0]


@dataclass
class BodyFrame:
    """The robot body at frame t: mask (H, W) bool and expected backward flow (None on the first frame)."""

    mask: np.ndarray
    flow: np.ndarray | None
    source: str  # "urdf" | "rendered"


class OpticalFlowFeature(Feature):
    """Dense optical flow between consecutive frames (DIS by default; Farneback; TV-L1 with opencv-contrib)."""

    name = "flow"
    stateful = True
    config_model: ClassVar[type[FeatureConfig]] = FlowSettings
    config: FlowSettings

    def __init__(self, task: TaskModel, config: Mapping[str, Any] | None = None) -> None:
        super().__init__(task, config)
        self.settings = FlowConfig.from_mapping(dict(self.config))
        self.engine = FlowEngine(self.settings)
        self._previous: np.ndarray | None = None

    def reset(self) -> None:
        self._previous = None

    def compute(self, observation: Observation, cache: FeatureCache) -> FlowFrame | None:
        if observation.frame is None:
            return None
        grey = prepare(observation.frame, self.settings)
        previous = self._previous
        if previous is not None and previous.shape != grey.shape:
            previous = None
        flow = None
        key = None
        if previous is not None:
            key = digest("flow", repr(self.settings), grey, previous)
            stored = MEMO.get(key)
            if stored is None:
                # float16 always (memo or not), so a replay gives the same numbers as the first pass
                stored = self.engine(grey, previous).astype(np.float16)
                MEMO.put(key, stored)
            flow = stored.astype(np.float32)
        self._previous = grey
        frame = FlowFrame(grey=grey, previous_grey=previous, flow=flow)
        frame.memo["key"] = key
        return frame


class BodyProjectionFeature(Feature):
    """Robot body mask and expected flow from the URDF at the joint positions (or rendered body images)."""

    name = "body"
    stateful = True
    config_model: ClassVar[type[FeatureConfig]] = BodySettings
    config: BodySettings

    def __init__(self, task: TaskModel, config: Mapping[str, Any] | None = None) -> None:
        super().__init__(task, config)
        self.width = int(self.config.get("width", DEFAULT_WIDTH))
        self.source = str(self.config.get("source", "auto"))  # auto | urdf | rendered
        self.dilate = int(self.config.get("dilate_px", 2))
        self.poses = CameraPoses(task, self.config)
        self._previous: tuple[np.ndarray, np.ndarray] | None = None  # (q, camera pose)
        self._previous_render: np.ndarray | None = None
        self._render_flow: FlowEngine | None = None

    def reset(self) -> None:
        self._previous = None
        self._previous_render = None

    def _rendered(self, observation: Observation, size: tuple[int, int]) -> BodyFrame | None:
        render = getattr(observation, "rendered_body", None)
        if render is None:
            return None
        grey = cv2.cvtColor(render, cv2.COLOR_RGB2GRAY) if render.ndim == 3 else render
        grey = cv2.resize(grey, size, interpolation=cv2.INTER_AREA) if grey.shape[1] != size[0] else grey
        mask = grey > 8  # the renderer's background is black (thesis: threshold + contours)
        if self._render_flow is None:
            self._render_flow = FlowEngine(FlowConfig(method="dis", preset="fast", equalize=False, width=0))
        previous, self._previous_render = self._previous_render, np.ascontiguousarray(grey)
        flow = None if previous is None else self._render_flow(self._previous_render, previous)
        if flow is not None:
            flow[~mask] = 0.0
        return BodyFrame(mask=self._dilated(mask), flow=flow, source="rendered")

    def _dilated(self, mask: np.ndarray) -> np.ndarray:
        if self.dilate <= 0:
            return mask
        kernel = np.ones((2 * self.dilate + 1, 2 * self.dilate + 1), np.uint8)
        return cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)

    def compute(self, observation: Observation, cache: FeatureCache) -> BodyFrame | None:
        frame_shape = None if observation.frame is None else observation.frame.shape
        size = working_size(frame_shape, self.task, self.width)
        if self.source in ("auto", "rendered"):
            rendered = self._rendered(observation, size)
            if rendered is not None or self.source == "rendered":
                return rendered
        q = self.poses.configuration(observation.joint_positions, observation.joint_names)
        pose = self.poses.pose(observation.camera_pose, observation.joint_positions, observation.joint_names)
        model = self.poses.model
        if q is None or pose is None or model is None:
            return None
        K = intrinsics_at(self.task, size)
        previous, self._previous = self._previous, (q, pose)
        if previous is None:
            mask = body_mask(model, q, pose, K, size[0], size[1]) > 0
            return BodyFrame(mask=self._dilated(mask), flow=None, source="urdf")
        key = digest("body", str(model.urdf_path), str(size), str(self.dilate), K, previous[0], q, previous[1], pose)
        stored = MEMO.get(key)
        if stored is not None:
            packed, raw_mask_packed, values = stored
            mask = np.unpackbits(packed, count=size[0] * size[1]).reshape(size[1], size[0]).astype(bool)
            raw = np.unpackbits(raw_mask_packed, count=size[0] * size[1]).reshape(size[1], size[0]).astype(bool)
            flow = np.zeros((size[1], size[0], 2), np.float32)
            flow[raw] = values.astype(np.float32)
            return BodyFrame(mask=mask, flow=flow, source="urdf")
        forward, mask8 = expected_body_flow(model, previous[0], q, previous[1], pose, K, size, at="now",
                                            return_mask=True)
        # projection's flow points t-1 -> t at pixels of t; ours is backward (towards t-1)
        raw = mask8 > 0
        values = (-forward[raw]).astype(np.float16)  # float16 always, as the memo stores it
        flow = np.zeros_like(forward)
        flow[raw] = values.astype(np.float32)
        MEMO.put(key, (np.packbits(self._dilated(raw)), np.packbits(raw), values))
        return BodyFrame(mask=self._dilated(raw), flow=flow, source="urdf")


class ExpectedCameraMotionFeature(Feature):
    """Image motion of a static scene at depth Z caused by the camera's motion (Eq. 4.1/4.2)."""

    name = "expected_camera_motion"
    stateful = True
    config_model: ClassVar[type[FeatureConfig]] = ExpectedCameraMotionSettings
    config: ExpectedCameraMotionSettings

    def __init__(self, task: TaskModel, config: Mapping[str, Any] | None = None) -> None:
        super().__init__(task, config)
        self.width = int(self.config.get("width", DEFAULT_WIDTH))
        self.depth = float(self.config.get("depth", DEFAULT_DEPTH_M))
        self.rotation = bool(self.config.get("rotation", True))
        self.poses = CameraPoses(task, self.config)
        self._previous: np.ndarray | None = None

    def reset(self) -> None:
        self._previous = None

    def compute(self, observation: Observation, cache: FeatureCache) -> Similarity | None:
        pose = self.poses.pose(observation.camera_pose, observation.joint_positions, observation.joint_names)
        previous, self._previous = self._previous, pose
        if pose is None or previous is None:
            return None
        frame_shape = None if observation.frame is None else observation.frame.shape
        size = working_size(frame_shape, self.task, self.width)
        return expected_similarity(previous, pose, intrinsics_at(self.task, size), size, self.depth,
                                   rotation=self.rotation)


class RegistrationFeature(Feature):
    """Similarity between consecutive frames with the robot body masked out.

    ``method``: ``flow`` (default: a RANSAC similarity fit to the dense flow, about 1 ms, which the
    online budget affords) or ``fourier_mellin`` (thesis; about 10 ms at 320x240).
    """

    name = "registration"
    requires = ("flow", "body")
    stateful = True
    config_model: ClassVar[type[FeatureConfig]] = RegistrationSettings
    config: RegistrationSettings

    def __init__(self, task: TaskModel, config: Mapping[str, Any] | None = None) -> None:
        super().__init__(task, config)
        self.method = str(self.config.get("method", "flow"))
        if self.method not in ("fourier_mellin", "flow"):
            from taskmon.errors import TaskmonError

            raise TaskmonError(f"features.registration.method: unknown method {self.method!r} "
                               f"(fourier_mellin, flow)")
        self.mask_body = bool(self.config.get("mask_body", True))
        self.fm = FourierMellin(angles=int(self.config.get("angles", 360)))
        self._previous_mask: np.ndarray | None = None

    def reset(self) -> None:
        self._previous_mask = None

    def _body_mask(self, cache: FeatureCache, shape: tuple[int, int]) -> np.ndarray | None:
        if not self.mask_body:
            return None
        try:
            body = cache.get("body")
        except Exception:  # noqa: BLE001 - no robot model: register the whole frame
            return None
        if body is None or body.mask.shape != shape:
            return None
        return body.mask

    def compute(self, observation: Observation, cache: FeatureCache) -> Similarity | None:
        frame: FlowFrame | None = cache.get("flow")
        if frame is None:
            return None
        mask = self._body_mask(cache, frame.grey.shape)
        previous_mask, self._previous_mask = self._previous_mask, mask
        if frame.flow is None or frame.previous_grey is None:
            return None
        key = digest("registration", self.method, str(self.fm.angles), frame.memo.get("key"),
                     None if mask is None else np.packbits(mask),
                     None if previous_mask is None else np.packbits(previous_mask))
        stored = MEMO.get(key)
        if stored is not None:
            return stored
        if self.method == "flow":
            both = mask if previous_mask is None else (mask | previous_mask if mask is not None else previous_mask)
            result = from_flow(frame.flow, both)
        else:
            result = self.fm(frame.previous_grey, frame.grey, previous_mask, mask)
        MEMO.put(key, result)
        return result


def camera_flow(cache: FeatureCache) -> np.ndarray | None:
    """Backward flow the registered camera motion explains, memoised on the frame's FlowFrame."""
    frame: FlowFrame | None = cache.get("flow")
    if frame is None or frame.flow is None:
        return None
    if "camera_flow" not in frame.memo:
        registration: Similarity | None = cache.get("registration")
        h, w = frame.grey.shape
        frame.memo["camera_flow"] = (np.zeros((h, w, 2), np.float32) if registration is None
                                     else registration.backward_flow(h, w))
    return frame.memo["camera_flow"]


def flow_variant(cache: FeatureCache, variant: str) -> np.ndarray | None:
    """The flow a detector learns from: plain, registered (camera motion removed), masked (body zeroed), both.

    Registered flow is the flow minus the flow the registration explains,
    rather than the flow of re-warped images: equal up to interpolation,
    without a second flow computation per frame.
    """
    frame: FlowFrame | None = cache.get("flow")
    if frame is None or frame.flow is None:
        return None
    key = f"variant:{variant}"
    if key in frame.memo:
        return frame.memo[key]
    out = frame.flow
    if variant in ("registered", "masked_registered"):
        out = out - camera_flow(cache)
    if variant in ("masked", "masked_registered"):
        body: BodyFrame | None = cache.get("body")
        if body is not None and body.mask.shape == out.shape[:2]:
            out = out.copy()
            out[body.mask] = 0.0
    frame.memo[key] = out
    return out


VARIANTS = ("plain", "registered", "masked", "masked_registered")
VARIANT_FEATURES = {"plain": ("flow",), "registered": ("flow", "registration"), "masked": ("flow", "body"),
                    "masked_registered": ("flow", "registration", "body")}
