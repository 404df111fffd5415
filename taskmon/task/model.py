"""Pydantic models of a task YAML: what the robot does and what to expect.

A task model is symbolic knowledge written by a roboticist: the actions the
robot executes, how long each may take, where in the image to look, which
motion and which sensor readings are expected while it runs, and which
failure modes exist. Learned detectors score frames; this model frames and
explains their scores.

Every model forbids unknown keys: a misspelt key must be an error, never a
silently ignored setting. Cross-field checks that need the whole task (ids
unique, references resolve, the action graph reaches every action) live in
:mod:`taskmon.task.checks` so that they can report every problem with its
position in the file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    PrivateAttr,
    Tag,
    field_validator,
    model_validator,
)

from taskmon.common import FusionStrategy

SCHEMA_VERSION = 1

Modality = Literal["video", "joints", "wrench", "gripper", "tactile", "human_actions"]


class Strict(BaseModel):
    """Base for every task-model section: unknown keys are errors."""

    model_config = ConfigDict(extra="forbid", frozen=False)


class Intrinsics(Strict):
    """Pinhole camera intrinsics in pixels."""

    fx: float = Field(gt=0)
    fy: float = Field(gt=0)
    cx: float
    cy: float

    def matrix(self) -> list[list[float]]:
        return [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]]


class Camera(Strict):
    """The camera the robot watches its task with."""

    frame: str = Field(description="Name of the camera's optical frame in the URDF (z forward, x right, y down).")
    width: int = Field(gt=0, description="Image width in pixels.")
    height: int = Field(gt=0, description="Image height in pixels.")
    intrinsics: Intrinsics
    fps: float = Field(default=30.0, gt=0, description="Nominal frame rate of the video.")


class Robot(Strict):
    """The robot model used for kinematics and body projection."""

    name: str
    urdf: str = Field(
        description="Path to a URDF (relative to the task file) or 'bundled:<id>' for a URDF shipped with "
        "taskmon (bundled:mobile_manipulator), or 'example-robot-data:<name>' when that package is installed."
    )
    camera: Camera | None = None
    base_frame: str | None = Field(default=None, description="Frame the camera pose is expressed in.")
    end_effector_frame: str | None = None
    gripper_thresholds: tuple[float, float] | None = Field(
        default=None,
        description="Gripper joint positions [closed_below, open_above] mapping the joint to the gripper state "
        "+0.5 closed, 0 partially closed, -0.5 open (thesis section 5.2).",
    )


class BoxROI(Strict):
    """A fixed region of interest in pixels: [x0, y0, x1, y1], x1 > x0, y1 > y0."""

    name: str
    box: tuple[int, int, int, int]


class ObjectROI(Strict):
    """A region of interest given by named objects (boxes in object_boxes.json).

    The crop is the union of the objects' boxes across the action's frames,
    along ``axis`` ("x": full height, union of horizontal extents, as in
    thesis chapter 6; "y": full width; "xy": union in both).
    """

    name: str
    objects: list[str] = Field(min_length=1)
    axis: Literal["x", "y", "xy"] = "x"
    margin: int = Field(default=0, ge=0, description="Pixels added on each side of the union.")
    exclude: list[str] = Field(
        default_factory=list,
        description="Objects whose own boxes (grown by exclude_margin) are cut out of the region, e.g. the "
                    "books beside the one being placed without the placed book. Region statistics "
                    "(motion_expectation) honour it; video crops ignore it.")
    exclude_margin: int = Field(default=4, ge=0, description="Pixels added on each side of an excluded box.")


ROI = Annotated[BoxROI | ObjectROI, Field(union_mode="left_to_right")]


class SceneMotion(Strict):
    """Whether motion of the scene is expected in a region during the action."""

    roi: str = Field(description="Name of a region of interest of this action.")
    expected: Literal["none", "some", "any"] = Field(
        description="'none': the region should stay still (after camera compensation); 'some': motion must "
        "appear (a person approaching); 'any': no expectation."
    )


class Motions(Strict):
    """Motion expected in the image while the action runs (thesis chapter 4)."""

    camera: Literal["static", "moving", "any"] = Field(
        default="any", description="Camera motion from kinematics (the head or torso moves)."
    )
    body_visible: bool = Field(default=True, description="The robot's body is visible in the camera image.")
    scene: list[SceneMotion] = Field(default_factory=list)


Signal = Annotated[
    str,
    Field(
        pattern=r"^(gripper|force|torque|wrench\.(fx|fy|fz|tx|ty|tz)|joint\.[A-Za-z0-9_\-]+|tactile\.(sum|max|\d+))$",
        description="gripper | force (|f|) | torque (|t|) | wrench.fx..tz | joint.<name> | tactile.sum | "
        "tactile.max | tactile.<index>",
    ),
]


class Expectation(Strict):
    """A symbolic expectation on a signal during one action.

    ``when`` says when the bound must hold:
    - ``always``: at every frame while the action runs (after ``after_s``);
    - ``eventually``: at least once within ``within_s`` seconds of the action start;
    - ``at_end``: at the last frame of the action.

    ``relative_to: action_start`` compares the reading with the signal's value at the action start (its
    first reading after ``after_s``) instead of its raw value: with ``change: difference`` (the default) the
    bounds apply to ``value - start``, with ``change: ratio`` to ``value / start`` (``above: 0.65``: the
    wrist keeps at least 65 % of the load it carried when the action began, so nothing fell off).
    A ratio whose start value is within 1e-6 of zero has no opinion.
    """

    name: str
    signal: Signal
    above: float | Literal["learn"] | None = Field(
        default=None, description="Lower bound; 'learn': `taskmon fit` places it below the nominal minimum.")
    below: float | Literal["learn"] | None = Field(
        default=None, description="Upper bound; 'learn': `taskmon fit` places it above the nominal maximum.")
    margin: float = Field(
        default=1.0, ge=0,
        description="For a learned bound: how far beyond the nominal extreme it lies, in spreads of the "
        "per-trial (and per-session) extremes.",
    )
    when: Literal["always", "eventually", "at_end"] = "always"
    within_s: float | None = Field(default=None, gt=0)
    after_s: float = Field(default=0.0, ge=0, description="Ignore this many seconds after the action starts.")
    tare: bool = Field(
        default=False,
        description="Subtract the signal's value at the start of the trial (removes a force-torque bias).",
    )
    relative_to: Literal["action_start"] | None = Field(
        default=None,
        description="action_start: bound the change since the action's first reading (after after_s), not the "
        "raw value.")
    change: Literal["difference", "ratio"] = Field(
        default="difference",
        description="With relative_to: bound value - start (difference) or value / start (ratio).")
    description: str | None = None

    @property
    def learns(self) -> bool:
        """A bound of this expectation is placed by ``taskmon fit`` (``above: learn`` or ``below: learn``)."""
        return self.above == "learn" or self.below == "learn"

    @model_validator(mode="after")
    def _bounds(self) -> Expectation:
        if self.above is None and self.below is None:
            raise ValueError("an expectation needs 'above', 'below' or both")
        if isinstance(self.above, float | int) and isinstance(self.below, float | int) and self.above >= self.below:
            raise ValueError(f"'above' ({self.above}) must be smaller than 'below' ({self.below})")
        if self.when == "eventually" and self.within_s is None:
            raise ValueError("when: eventually needs 'within_s' (seconds from the action start)")
        if self.change != "difference" and self.relative_to is None:
            raise ValueError(f"'change: {self.change}' needs 'relative_to: action_start'")
        if self.relative_to is not None and self.learns:
            raise ValueError("a bound relative to the action start cannot be learned: write it as a number "
                             "(e.g. 'above: 0.7' with 'change: ratio')")
        return self


#: The end effector's box: recorded in a trial's object boxes, or projected from the URDF (forward kinematics).
END_EFFECTOR = "end_effector"

ObjectPredicate = Literal["visible", "inside", "near", "moved", "still", "keeps_size"]

#: Per predicate: its threshold key, the default threshold, and whether the value must be at least
#: (True) or at most (False) the threshold.
PREDICATE_THRESHOLDS: dict[str, tuple[str, float, bool]] = {
    "visible": ("fraction", 0.5, True),
    "inside": ("fraction", 0.8, True),
    "near": ("within_px", 10.0, False),
    "moved": ("by_px", 20.0, True),
    "still": ("within_px", 5.0, False),
    "keeps_size": ("within_fraction", 0.3, False),
}
#: Per predicate: the reference keys it takes (required ones first).
_PREDICATE_KEYS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "visible": ((), ()),
    "inside": (("of",), ()),
    "near": ((), ("to",)),
    "moved": ((), ("relative_to",)),
    "still": ((), ("relative_to",)),
    "keeps_size": ((), ("relative_to",)),
}


class ObjectExpectation(Strict):
    """A symbolic expectation on the objects in the image (their boxes in object_boxes.json).

    ``predicate`` says what must hold of ``object``:
    - ``visible``: at least ``fraction`` (default 0.5) of its box lies in the image;
    - ``inside``: at least ``fraction`` (default 0.8) of its box lies inside ``of`` (an object's box or a
      fixed-box region of this action);
    - ``near``: its box is at most ``within_px`` (default 10) pixels from the box of ``to`` (default
      ``end_effector``: the object moves with the gripper);
    - ``moved``: its box centre moved at least ``by_px`` (default 20) pixels since the action started
      (since ``after_s``), optionally ``relative_to`` another object (cancels the camera's own motion);
    - ``still``: its box centre moved at most ``within_px`` (default 5) pixels since then;
    - ``keeps_size``: its box's width and height each changed by at most ``within_fraction`` (default
      0.3) of their size since the action started (since ``after_s``), optionally ``relative_to`` another
      object (its box's change divided out: the camera coming closer scales both; an item whose
      packaging opens or that comes apart grows against the gripper's box).

    Pixels are pixels of the task camera's image (``robot.camera.width``): distances in a trial
    recorded at another width are scaled to it. ``when``, ``within_s`` and ``after_s`` mean what they
    mean for signal expectations. A frame without a box for an object is no opinion (occlusion), never
    a violation, except for ``visible``, whose answer it is.
    """

    name: str
    object: str = Field(description="Name of the object (a key of the trial's object boxes).")
    predicate: ObjectPredicate
    of: str | None = Field(default=None, description="inside: the container object, or a fixed-box region.")
    to: str | None = Field(default=None, description="near: the other object (default end_effector).")
    relative_to: str | None = Field(default=None,
                                    description="moved / still / keeps_size: measure the motion (size change) "
                                    "relative to this object.")
    fraction: float | None = Field(default=None, gt=0, le=1,
                                   description="visible / inside: the box's area fraction that must lie in.")
    within_px: float | None = Field(default=None, ge=0, description="near / still: at most this many pixels.")
    by_px: float | None = Field(default=None, gt=0, description="moved: at least this many pixels.")
    within_fraction: float | None = Field(
        default=None, gt=0, description="keeps_size: the largest relative change of the box's width or height.")
    when: Literal["always", "eventually", "at_end"] = "always"
    within_s: float | None = Field(default=None, gt=0)
    after_s: float = Field(default=0.0, ge=0, description="Ignore this many seconds after the action starts.")
    description: str | None = None

    @model_validator(mode="after")
    def _keys(self) -> ObjectExpectation:
        required, optional = _PREDICATE_KEYS[self.predicate]
        for key in required:
            if getattr(self, key) is None:
                raise ValueError(f"predicate {self.predicate!r} needs {key!r}")
        for key in ("of", "to", "relative_to"):
            if getattr(self, key) is not None and key not in required + optional:
                raise ValueError(f"{key!r} does not apply to predicate {self.predicate!r}")
        own = PREDICATE_THRESHOLDS[self.predicate][0]
        for key in ("fraction", "within_px", "by_px", "within_fraction"):
            if getattr(self, key) is not None and key != own:
                raise ValueError(f"{key!r} does not apply to predicate {self.predicate!r} (it takes {own!r})")
        if self.when == "eventually" and self.within_s is None:
            raise ValueError("when: eventually needs 'within_s' (seconds from the action start)")
        return self

    @property
    def target(self) -> str | None:
        """The other object (or region) the predicate relates ``object`` to."""
        if self.predicate == "near":
            return self.to or END_EFFECTOR
        return self.of if self.predicate == "inside" else self.relative_to

    @property
    def threshold(self) -> float:
        key, default, _ = PREDICATE_THRESHOLDS[self.predicate]
        value = getattr(self, key)
        return default if value is None else float(value)

    @property
    def at_least(self) -> bool:
        """True when the predicate's value must be at least its threshold, False when at most."""
        return PREDICATE_THRESHOLDS[self.predicate][2]


def _expectation_kind(value: Any) -> str:
    if isinstance(value, dict):
        return "ObjectExpectation" if "object" in value or "predicate" in value else "Expectation"
    return "ObjectExpectation" if isinstance(value, ObjectExpectation) else "Expectation"


#: An action's expectation: on a signal (``signal:``) or on objects (``object:`` and ``predicate:``).
AnyExpectation = Annotated[
    Annotated[Expectation, Tag("Expectation")] | Annotated[ObjectExpectation, Tag("ObjectExpectation")],
    Discriminator(_expectation_kind),
]


class Duration(Strict):
    """Bounds on an action's duration in seconds."""

    min: float = Field(default=0.0, ge=0)
    max: float | None = Field(default=None, gt=0)


class Action(Strict):
    """One robot action (skill) of the task."""

    id: int = Field(ge=0, description="Value of this action in robot_actions.npy / the recorded timeline.")
    name: str = Field(pattern=r"^[A-Za-z][A-Za-z0-9_\-]*$")
    description: str | None = None
    duration: Duration = Field(default_factory=Duration)
    relevant: bool = Field(default=True, description="Frames of this action are sampled by video classifiers.")
    rois: list[ROI] = Field(default_factory=list)
    motions: Motions = Field(default_factory=Motions)
    expectations: list[AnyExpectation] = Field(
        default_factory=list,
        description="Expectations on signals (signal: ...) and on objects (object: ..., predicate: ...).")

    @property
    def signal_expectations(self) -> list[Expectation]:
        """The expectations on signals (bounds on gripper, force, joints, tactile)."""
        return [e for e in self.expectations if isinstance(e, Expectation)]

    @property
    def object_expectations(self) -> list[ObjectExpectation]:
        """The expectations on objects (predicates over object boxes)."""
        return [e for e in self.expectations if isinstance(e, ObjectExpectation)]


class ActionGraph(Strict):
    """The expected order of actions, as a directed graph over action names.

    Without ``edges`` the actions follow each other in the listed order.
    Loops and alternatives are allowed; ``start`` names the first action(s).
    """

    start: list[str] = Field(default_factory=list)
    edges: list[tuple[str, str]] = Field(default_factory=list)
    end: list[str] = Field(default_factory=list, description="Actions after which the task may finish.")


class FailureMode(Strict):
    """A way the task can fail, as an operator should read it."""

    name: str = Field(pattern=r"^[A-Za-z][A-Za-z0-9_\-]*$")
    class_id: int = Field(ge=1, description="Outcome id in labels (0 is nominal).")
    actions: list[str] = Field(min_length=1, description="Names of the actions in which it can occur.")
    description: str
    recovery: str | None = Field(default=None, description="Hint shown to the operator.")
    signatures: list[str] = Field(
        default_factory=list,
        description="Detector or expectation names whose alarm points to this failure mode.",
    )
    persists: bool = Field(
        default=False,
        description="Its effect lasts (a dropped object, a fallen book): once confirmed, the trial stays failed "
        "until an action in `repaired_by` runs, and later actions are reported as its consequences. False for "
        "failures that pass (a push, an occlusion).",
    )
    repaired_by: list[str] = Field(
        default_factory=list,
        description="Names of recovery actions that repair a lasting failure; after one begins the monitor "
        "stops holding the failure.",
    )


class DetectorSpec(Strict):
    """A detector to run on this task: its plugin name and its configuration."""

    type: str = Field(description="Entry-point name in the taskmon.detectors group.")
    name: str | None = Field(default=None, description="Instance name; defaults to the type.")
    config: dict[str, Any] = Field(default_factory=dict)
    weight: float = Field(default=1.0, ge=0)
    kinematic: bool = Field(
        default=False, description="For binary_threshold fusion: an alarm of this detector forces score 1."
    )
    target_trial_fpr: float | None = Field(
        default=None, ge=0, lt=1,
        description="Trial-level calibration of this detector alone: at most this share of nominal calibration "
        "trials may raise an alarm anywhere (overrides fusion.target_trial_fpr for it; unset: fusion's, or the "
        "frame-quantile mode).",
    )

    @property
    def instance_name(self) -> str:
        return self.name or self.type


class Fusion(Strict):
    """How per-detector votes are fused per action."""

    strategy: FusionStrategy = FusionStrategy.MAX
    k: int = Field(default=1, ge=1, description="For k_of_n: alarms needed.")
    min_duration_s: float | Literal["learn"] = Field(
        default=0.0,
        description="An alarm must persist this long (seconds >= 0) before the action is called failed; 'learn': "
        "`taskmon fit` sets it from how long alarms last on nominal calibration trials.",
    )
    target_trial_fpr: float | None = Field(
        default=None, ge=0, lt=1,
        description="Trial-level calibration: thresholds are set so that at most this share of nominal "
        "calibration trials raise a fused alarm anywhere (e.g. 0.01). Unset: each threshold is the "
        "(1 - target_fpr) quantile of nominal frame scores (frame mode).",
    )

    @field_validator("min_duration_s")
    @classmethod
    def _non_negative(cls, value: float | str) -> float | str:
        if not isinstance(value, str) and value < 0:
            raise ValueError(f"must be >= 0 seconds or 'learn', got {value}")
        return value

    @property
    def learn_min_duration(self) -> bool:
        return self.min_duration_s == "learn"

    def min_duration(self, learned: float | None = None) -> float:
        """The persistence window in seconds (``learned`` when the YAML says 'learn'; 0 before it is learned)."""
        if isinstance(self.min_duration_s, str):
            return float(learned or 0.0)
        return float(self.min_duration_s)


class HumanAction(Strict):
    id: int = Field(ge=0)
    name: str


class TaskModel(Strict):
    """A task: the robot, its actions, what to expect and how it can fail."""

    schema_version: Literal[1] = Field(description="Version of the task YAML schema.")
    task: str = Field(pattern=r"^[A-Za-z][A-Za-z0-9_\-]*$")
    description: str | None = None
    source: str | None = Field(default=None, description="Where the task and its failure modes come from.")
    robot: Robot
    modalities: list[Modality] = Field(min_length=1)
    actions: list[Action] = Field(min_length=1)
    action_graph: ActionGraph = Field(default_factory=ActionGraph)
    failure_modes: list[FailureMode] = Field(default_factory=list)
    human_actions: list[HumanAction] = Field(default_factory=list)
    objects: list[str] = Field(
        default_factory=list,
        description="Names of the objects the trials have boxes for (object_boxes.json), which object "
                    "expectations may name; end_effector and the objects of object regions are always known.")
    detectors: list[DetectorSpec] = Field(default_factory=list)
    fusion: Fusion = Field(default_factory=Fusion)
    features: dict[str, dict[str, Any]] = Field(
        default_factory=dict,
        description="Configuration of shared per-frame features by name (e.g. flow: {method: dis}).",
    )
    _source_path: Path | None = PrivateAttr(default=None)
    #: Where the task was read from and the position of each field there (set by the loader), for
    #: errors found after loading (a plugin's config, checked in the detectors layer).
    _source_file: str | None = PrivateAttr(default=None)
    _locator: Any = PrivateAttr(default=None)

    def __eq__(self, other: object) -> bool:
        """Two tasks are equal when their fields are: where they were read from does not count."""
        if not isinstance(other, TaskModel):
            return NotImplemented
        return self.__dict__ == other.__dict__

    __hash__ = None  # type: ignore[assignment]  # mutable, like every pydantic model

    # -- look-ups used everywhere -------------------------------------------------
    def action_by_id(self, action_id: int) -> Action | None:
        for action in self.actions:
            if action.id == action_id:
                return action
        return None

    def action_by_name(self, name: str) -> Action | None:
        for action in self.actions:
            if action.name == name:
                return action
        return None

    def failure_mode_by_class(self, class_id: int) -> FailureMode | None:
        for mode in self.failure_modes:
            if mode.class_id == class_id:
                return mode
        return None

    def failure_mode_by_name(self, name: str) -> FailureMode | None:
        for mode in self.failure_modes:
            if mode.name == name:
                return mode
        return None

    def expectation_names(self) -> frozenset[str]:
        """The names of every action's expectations (signal and object): what a signature may call one."""
        return frozenset(e.name for a in self.actions for e in a.expectations)

    def known_objects(self) -> list[str]:
        """Objects an object expectation may name: ``objects``, those of object regions, end_effector."""
        names = list(self.objects)
        for action in self.actions:
            for roi in action.rois:
                names += getattr(roi, "objects", None) or []
        return list(dict.fromkeys([*names, END_EFFECTOR]))

    def outcome_names(self) -> dict[int, str]:
        """Outcome id -> name: 0 nominal plus every failure mode."""
        names = {0: "nominal"}
        names.update({m.class_id: m.name for m in self.failure_modes})
        return names
