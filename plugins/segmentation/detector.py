"""The causal MS-TCN as a monitor detector: an early warning from the predicted outcome.

At every frame the causal network (outputs depend on the past only) gives
a distribution over the trial's outcome (nominal or one of the task's
failure modes) and the human's current action. The raw score is
1 - P(nominal): it rises as the evidence for a failure accumulates, often
before the failure is certain, which is the point of an early warning. The
most likely failure class names the failure mode. The human-action
predictions, collected frame by frame, come back at the end of the trial
in ``Score.details.human_actions`` (a list of report ``Segment``
dictionaries) for the report.

It learns from labelled failures (``learns_from_failures``): the outcome
head needs examples of every failure mode.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator
from taskmon_plugins.segmentation.model import DEFAULTS, OnlineRunner, SegmentationModel

from taskmon.detectors.config import DetectorConfig
from taskmon.detectors.contract import Detector, FrameContext, ProgressCallback, Score, ScoreDetails
from taskmon.errors import PluginError
from taskmon.metrics.segmentation import accuracy_by_progress, outcome_accuracy, segmentation_scores
from taskmon.task.model import TaskModel
from taskmon.trial.trial import Trial, action_segments


class SegmentationConfig(DetectorConfig):
    """Settings of the ``segmentation`` detector: the causal MS-TCN and its training (defaults: model.DEFAULTS)."""

    variant: Literal["B"] = Field(default="B", description=(
        "B: frame-wise network (the monitor runs online; variant A is in the benchmarks)."))
    causal: bool = Field(default=True, description="Causal convolutions; must be true for the monitor.")
    stages: int = Field(default=DEFAULTS["stages"], ge=1, description="MS-TCN refinement stages.")
    layers: int = Field(default=DEFAULTS["layers"], ge=1, description="Dilated layers per stage.")
    channels: int = Field(default=DEFAULTS["channels"], ge=1, description="Channels per layer.")
    dropout: float = Field(default=DEFAULTS["dropout"], ge=0, lt=1, description="Dropout.")
    modalities: list[Literal["rgb", "flow", "wrench", "gripper", "joints"]] = Field(
        default_factory=lambda: list(DEFAULTS["modalities"]), description="Inputs of the network.")
    heads: list[Literal["outcome", "human", "robot"]] = Field(
        default_factory=lambda: list(DEFAULTS["heads"]), description="Outputs (heads the task has no classes for "
        "are left out).")
    head_weights: dict[str, float] = Field(default_factory=dict, description="Loss weight per head (default 1).")
    smoothing: float = Field(default=DEFAULTS["smoothing"], ge=0, description="Weight of the smoothing loss.")
    tau: float = Field(default=DEFAULTS["tau"], gt=0, description="Clip of the smoothing loss.")
    lr: float = Field(default=DEFAULTS["lr"], gt=0, description="Learning rate.")
    epochs: int = Field(default=DEFAULTS["epochs"], ge=0, description="Training epochs.")
    batch_size: int = Field(default=DEFAULTS["batch_size"], ge=1, description="Trials per batch.")
    val_fraction: float = Field(default=DEFAULTS["val_fraction"], ge=0, lt=1, description="Share held out.")
    patience: int = Field(default=DEFAULTS["patience"], ge=0, description="Epochs without gain before stopping.")
    per_action_samples: int = Field(default=DEFAULTS["per_action_samples"], ge=1, description=(
        "Frames per action for variant A."))
    backbone: str = Field(default=DEFAULTS["backbone"], description="small_cnn or torchvision:<arch>.")
    backbone_epochs: int = Field(default=DEFAULTS["backbone_epochs"], ge=0, description="Epochs of small_cnn.")
    backbone_frames: int = Field(default=DEFAULTS["backbone_frames"], ge=1, description="Frames small_cnn trains on.")
    backbone_dim: int = Field(default=64, ge=1, description="Feature size of small_cnn.")
    backbone_size: tuple[int, int] | None = Field(default=None, description=(
        "Input size of the backbone; null: 64x48 for small_cnn, 224x224 for torchvision."))
    backbone_weights: str | None = Field(default=None, description="Weights file of a torchvision backbone.")
    flow_size: tuple[int, int] = Field(default=tuple(DEFAULTS["flow_size"]), description="Flow working size (w, h).")
    flow_grid: int = Field(default=DEFAULTS["flow_grid"], ge=1, description="Flow pooled on this grid per side.")
    use_dataset_features: bool = Field(default=DEFAULTS["use_dataset_features"], description=(
        "Read precomputed features of the dataset when every trial has them."))
    seed: int = Field(default=DEFAULTS["seed"], description="Seed of training.")

    @model_validator(mode="after")
    def _online(self) -> SegmentationConfig:
        if not self.causal:
            raise ValueError("the monitor runs online, so the network must be causal variant B (causal: true, "
                             "variant: B); offline variants are in the benchmarks")
        return self


class SegmentationDetector(Detector):
    """Outcome, human action and robot action per frame from a causal MS-TCN (thesis chapter 5)."""

    name: ClassVar[str] = "segmentation"
    version: ClassVar[str] = "1"
    modalities: ClassVar[tuple[str, ...]] = ("video", "wrench", "gripper")
    learns_from_failures: ClassVar[bool] = True
    config_model: ClassVar[type[DetectorConfig]] = SegmentationConfig
    config: SegmentationConfig
    #: Fast settings for the conformance kit (taskmon.testing.check_detector): a tiny MS-TCN, few epochs.
    check_config: ClassVar[dict[str, Any]] = {"stages": 1, "layers": 4, "channels": 8, "epochs": 4,
                                              "backbone_epochs": 1, "backbone_frames": 50, "batch_size": 4}

    def __init__(self, task: TaskModel, config: Mapping[str, Any] | None = None,
                 instance_name: str | None = None) -> None:
        super().__init__(task, config, instance_name)
        self.model = SegmentationModel(task, self.config.model_dump(exclude_none=True))
        self._runner: OnlineRunner | None = None
        self._tensors: Mapping[str, np.ndarray] = {}
        self._human: list[tuple[int, int, float, float, list[float]]] = []  # (class, frames, start, end, probs)

    # -- learning -------------------------------------------------------------------------------
    def fit(self, trials: Sequence[Trial], progress: ProgressCallback | None = None) -> None:
        labelled = [t for t in trials if t.labels.outcome is not None]
        if not labelled:
            raise PluginError("segmentation detector: needs trials with an outcome label (labels/*.json)")
        self.model.fit(labelled, progress)
        self._runner = None
        self.fitted = True

    # -- scoring ----------------------------------------------------------------------------------
    def reset(self) -> None:
        if self._runner is None and self.model.network is not None:
            self._runner = self.model.online()
        if self._runner is not None:
            self._runner.reset()
        self._human = []

    def _record_human(self, probs: np.ndarray, context: FrameContext) -> tuple[str, float]:
        k = int(np.argmax(probs))
        p = float(probs[k])
        if self._human and self._human[-1][0] == k:
            cls, start, t0, _, ps = self._human[-1]
            ps.append(p)
            self._human[-1] = (cls, start, t0, context.time, ps)
        else:
            self._human.append((k, context.index, context.time, context.time, [p]))
        return self.model.vocab.names["human"][k], p

    def score_frame(self, context: FrameContext) -> Score | None:
        if self._runner is None:
            self.reset()
            if self._runner is None:
                raise PluginError("segmentation detector: not trained (run taskmon fit first)")
        obs = context.observation
        out = self._runner.step(obs.frame, obs.wrench, obs.gripper, self.task.robot.name, obs.joint_positions)
        details = ScoreDetails()
        if "human" in out:
            name, p = self._record_human(out["human"], context)
            details.extras["human_action"] = name
            details.extras["human_action_confidence"] = round(p, 4)
        if "robot" in out:
            k = int(np.argmax(out["robot"]))
            details.extras["robot_action"] = self.model.vocab.names["robot"][k]
        if "outcome" not in out:
            return Score(float("nan"), details=details)
        return self._outcome_score(out["outcome"], details)

    def _outcome_score(self, probs: np.ndarray, details: ScoreDetails, when: str = "now") -> Score:
        names = self.model.vocab.names["outcome"]
        ids = self.model.vocab.ids["outcome"]
        nominal = ids.index(0) if 0 in ids else None
        p_nominal = float(probs[nominal]) if nominal is not None else 0.0
        failures = [i for i in range(len(ids)) if i != nominal]
        mode = None
        evidence = f"P(nominal) {when} = {p_nominal:.2f}"
        if failures:
            best = max(failures, key=lambda i: probs[i])
            mode = names[best]
            evidence += f"; most likely failure: {mode} ({float(probs[best]):.2f})"
        details.extras["outcome_probabilities"] = {n: round(float(p), 4) for n, p in zip(names, probs)}
        return Score(value=1.0 - p_nominal, evidence=evidence, failure_mode=mode, details=details)

    def human_segments(self) -> list[dict[str, Any]]:
        """The human actions predicted so far, as report ``Segment`` dictionaries."""
        names = self.model.vocab.names["human"]
        out = []
        for i, (k, start, t0, t1, ps) in enumerate(self._human):
            end = (self._human[i + 1][1] - 1) if i + 1 < len(self._human) else start + len(ps) - 1
            out.append({"label": names[k], "start": float(t0), "end": float(t1), "start_frame": int(start),
                        "end_frame": int(end), "confidence": round(float(np.mean(ps)), 4)})
        return out

    def trial_ended(self, context: FrameContext | None) -> Score | None:
        if self._runner is None or self._runner.frames == 0:
            return None
        segments = self.human_segments()
        last = self._last_outcome()
        if last is None:
            return Score(float("nan"), details=ScoreDetails(human_actions=segments)) if segments else None
        score = self._outcome_score(last, ScoreDetails(human_actions=segments), when="at the end")
        return score

    def _last_outcome(self) -> np.ndarray | None:
        return self._runner.last.get("outcome") if self._runner is not None else None

    # -- evaluation ---------------------------------------------------------------------------------
    def evaluate(self, trials: Sequence[Trial]) -> dict[str, Any]:
        """Outcome accuracy, segmentation scores and accuracy by progress (thesis Fig. 5.7)."""
        return evaluate_model(self.model, trials)

    # -- persistence -----------------------------------------------------------------------------------
    def state_tensors(self) -> dict[str, np.ndarray]:
        return self.model.state_tensors()

    def load_state_tensors(self, tensors: Mapping[str, np.ndarray]) -> None:
        self._tensors = tensors

    def extra_state(self) -> dict[str, Any]:
        return self.model.extra_state()

    def load_extra_state(self, state: Mapping[str, Any]) -> None:
        self.model.load(self._tensors, state)
        self._tensors = {}
        self._runner = None


def evaluate_model(model: SegmentationModel, trials: Sequence[Trial], bins: int = 10) -> dict[str, Any]:
    """Metrics of a trained model on labelled trials (offline pass; for a causal model equal to online)."""
    outcome_pred, outcome_true, correct_curves = [], [], []
    per_head: dict[str, tuple[list[np.ndarray], list[np.ndarray]]] = {"human": ([], []), "robot": ([], [])}
    end_of_action: dict[int, list[bool]] = {}
    for trial in trials:
        idx, probs = model.predict_trial(trial)
        if "outcome" in probs and trial.labels.outcome is not None:
            per_frame = model.vocab.decode("outcome", np.argmax(probs["outcome"], axis=1))
            outcome_pred.append(int(per_frame[-1]))
            outcome_true.append(int(trial.labels.outcome))
            correct = per_frame == trial.labels.outcome
            if model.config["variant"] == "B":
                correct_curves.append(correct)
                if trial.actions is not None:
                    for k, (_, _, end) in enumerate(action_segments(trial.actions)):
                        end_of_action.setdefault(k, []).append(bool(correct[end]))
        recorded_actions = None if trial.actions_predicted else trial.actions  # never score against a guess
        for head, truth in (("human", trial.human_actions), ("robot", recorded_actions)):
            if head in probs and truth is not None:
                per_head[head][0].append(model.vocab.decode(head, np.argmax(probs[head], axis=1)))
                per_head[head][1].append(np.asarray(truth)[idx])
    out: dict[str, Any] = {"trials": len(trials)}
    if outcome_true:
        out["outcome_accuracy"] = outcome_accuracy(outcome_pred, outcome_true)
    for head, (pred, true) in per_head.items():
        if pred:
            out[f"{head}_actions"] = segmentation_scores(pred, true)
    if correct_curves:
        edges, acc = accuracy_by_progress(correct_curves, bins)
        out["accuracy_by_progress"] = {"progress": edges.round(4).tolist(), "accuracy": acc.round(4).tolist()}
    if end_of_action:
        out["accuracy_at_action_end"] = {str(k): float(np.mean(v)) for k, v in sorted(end_of_action.items())}
    return out
