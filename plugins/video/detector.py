"""The video failure classifier as a taskmon detector (thesis chapters 5 and 6).

It learns from labelled failures (``learns_from_failures``), gives no
per-frame opinion, and speaks when there is a clip to judge: at the end of
an action (single-action mode: that action's clip; whole-trial modes: once
the last relevant action has ended) and at the end of the trial. The
verdict's raw score is the probability that something failed; its
``failure_mode`` is the task's failure mode the network asserts.

While the monitor runs, frames are kept downscaled (``buffer_side``) with
their object boxes and sensor readings; at a verdict they go through the
same preparation as recorded trials do offline, so ``taskmon eval`` and
``taskmon monitor`` agree on every clip.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
import torch
from pydantic import Field
from taskmon_plugins.video import sampling
from taskmon_plugins.video.clips import (
    SENSOR_STREAMS,
    PreparedTrial,
    SensorNorm,
    clip_inputs,
    prepare_frames,
    prepare_trial,
)
from taskmon_plugins.video.contact import contact_sheet, frames_with_boxes, write_jpeg
from taskmon_plugins.video.models import ClipClassifier, head_layout, streams_of
from taskmon_plugins.video.outcomes import LOSSES, OutcomeSpace, action_onset, outcome_at
from taskmon_plugins.video.rois import action_crop_rois, buffer_scale, downscale
from taskmon_plugins.video.sampling import AUGMENTATIONS, MIN_ACTION_FRAMES, START_JITTER
from taskmon_plugins.video.sampling import MODES as FRAME_SAMPLINGS
from taskmon_plugins.video.training import (
    Example,
    TrainResult,
    TrainSettings,
    loss_function,
    split_groups,
    train_classifier,
)

from taskmon.detectors.config import DetectorConfig
from taskmon.detectors.contract import (
    DEFAULT_TARGET_FPR,
    Calibration,
    Detector,
    FrameContext,
    ProgressCallback,
    Score,
    ScoreDetails,
    Threshold,
)
from taskmon.errors import PluginError, TrialError
from taskmon.observation import ActionState
from taskmon.task.model import TaskModel
from taskmon.trial.trial import Trial


@dataclass
class _Buffered:
    index: int
    time: float
    action_id: int | None
    frame: np.ndarray  # downscaled RGB
    boxes: dict[str, np.ndarray]
    sensors: dict[str, np.ndarray]


@dataclass
class ClipVerdict:
    """Probabilities of one clip (or of a trial, after test-time augmentation or Eq. 6.1)."""

    probabilities: np.ndarray
    value: float
    failure_mode: str | None
    indices: list[np.ndarray]


class VideoClassifierConfig(DetectorConfig):
    """Settings of the ``video_classifier`` detector (frame selection, model, training, verdicts)."""

    # frame selection (thesis 6.2)
    sampling: Literal[FRAME_SAMPLINGS] = Field(  # type: ignore[valid-type]
        default="action_subset", description="Frames of a clip: " + " | ".join(FRAME_SAMPLINGS) + ".")
    n_frames: int = Field(default=16, ge=1, description="Frames per clip.")
    size: int = Field(default=64, ge=8, description="Side of the network's input frames, px.")
    crop: bool = Field(default=True, description="Crop each action's regions of interest.")
    rois: dict[str, list[str]] | None = Field(default=None, description=(
        "ROI names to crop per action name; null: every ROI of the action."))
    train_augmentation: Literal[AUGMENTATIONS] = Field(  # type: ignore[valid-type]
        default="vfr", description="Frame-selection augmentation while training: null | vfr | random.")
    test_augmentation: Literal[AUGMENTATIONS] = Field(  # type: ignore[valid-type]
        default="vfr", description="Frame-selection augmentation while scoring: null | vfr | random.")
    augmentation_probability: float = Field(default=0.5, ge=0, le=1, description="Chance a clip is augmented.")
    vfr_counts: dict[str, int] = Field(default_factory=dict, description=(
        "Frames per action name when it is not the chosen action (vfr augmentation)."))
    min_action_frames: int = Field(default=MIN_ACTION_FRAMES, ge=1, description=(
        "Fewest frames an action needs to be sampled."))
    jitter: int = Field(default=START_JITTER, ge=0, description="Random shift of a clip's start, frames.")
    buffer_side: int = Field(default=256, ge=8, description="Side of the frame buffer kept while monitoring, px.")
    # model
    model: str = Field(default="small3d", description="small3d | r3d_18 | s3d | mvit_v1_b | mvit_v2_s.")
    width: int = Field(default=16, ge=1, description="Channels of small3d's first layer.")
    weights: str | None = Field(default=None, description="Pretrained weights file of a torchvision model.")
    streams: list[str] = Field(default_factory=lambda: ["rgb"], description="Input streams of the one head.")
    heads: list[list[str]] | None = Field(default=None, description="Streams per head (overrides streams).")
    variant: str | None = Field(default=None, description="Head layout I3D-A .. I3D-D (overrides heads).")
    dropout: float = Field(default=0.2, ge=0, lt=1, description="Dropout before each head.")
    loss: Literal[LOSSES] = Field(  # type: ignore[valid-type]
        default="multilabel", description="multilabel | multiclass.")
    aggregation_priority: list[str] | None = Field(default=None, description=(
        "Failure modes in the order a multi-label verdict names them; null: by class id."))
    # training
    epochs: int = Field(default=20, ge=0, description="Training epochs.")
    batch_size: int = Field(default=8, ge=1, description="Clips per batch.")
    lr: float = Field(default=1e-3, gt=0, description="Learning rate.")
    weight_decay: float = Field(default=1e-4, ge=0, description="Weight decay.")
    patience: int = Field(default=4, ge=0, description="Epochs without validation gain before stopping.")
    val_fraction: float = Field(default=0.2, ge=0, lt=1, description="Share of trials held out for validation.")
    seed: int = Field(default=0, description="Seed of sampling and initialisation.")
    threads: int | None = Field(default=None, description="Torch threads; null: torch's default.")
    progress: bool = Field(default=True, description="Print training progress.")
    balance: bool = Field(default=True, description="Balance classes while training.")
    # verdicts
    decision_threshold: float = Field(default=0.5, ge=0, le=1, description=(
        "Probability at which a failure mode is asserted."))
    artifacts_dir: str | None = Field(default=None, description="Folder for contact sheets of the verdicts.")


class VideoClassifierDetector(Detector):
    name = "video_classifier"
    version = "1"
    modalities = ("video",)
    #: sensor streams feed the network when its heads name them (this instance needs them then)
    optional_modalities = ("wrench", "gripper", "tactile")
    learns_from_failures = True
    per_action_thresholds = True
    #: Fast settings for the conformance kit (taskmon.testing.check_detector): 8 frames of 24 px, two epochs.
    check_config = {"n_frames": 8, "size": 24, "width": 4, "epochs": 2, "batch_size": 4, "progress": False,
                    "threads": 1, "patience": 5}

    config_model: ClassVar[type[DetectorConfig]] = VideoClassifierConfig
    config: VideoClassifierConfig

    def __init__(self, task: TaskModel, config: Mapping[str, Any] | None = None,
                 instance_name: str | None = None) -> None:
        super().__init__(task, config, instance_name)
        c = self.config
        self.heads = head_layout(c)
        self.streams = streams_of(self.heads)
        self.sensor_names = [s for s in self.streams if s in SENSOR_STREAMS]
        self.outcomes = OutcomeSpace.of_task(task, c["loss"], c["aggregation_priority"])
        self.rois = action_crop_rois(task, c["rois"])
        relevant = tuple(a.id for a in task.actions if a.relevant) or tuple(a.id for a in task.actions)
        counts = {}
        for name, count in dict(c["vfr_counts"] or {}).items():
            action = task.action_by_name(name)
            if action is None:
                raise PluginError(f"video_classifier config vfr_counts: task {task.task!r} has no action {name!r}")
            counts[action.id] = int(count)
        others = sampling.default_other_counts(relevant, int(c["n_frames"]))
        others.update(counts)
        self.sampler = sampling.SamplerConfig(
            mode=c["sampling"], n_frames=int(c["n_frames"]), relevant_ids=relevant,
            other_counts=tuple(sorted(others.items())), min_action_frames=int(c["min_action_frames"]),
            jitter=int(c["jitter"]), augmentation=c["train_augmentation"],
            augmentation_probability=float(c["augmentation_probability"]))
        self.model: ClipClassifier | None = None
        self.norm = SensorNorm()
        self.sensor_channels: dict[str, int] = {}
        self.train_result: TrainResult | None = None
        self.artifacts_dir: Path | None = Path(c["artifacts_dir"]) if c["artifacts_dir"] else None
        self._pending: Mapping[str, np.ndarray] | None = None
        self.reset()

    # -- model ---------------------------------------------------------------------------

    def needed_modalities(self) -> tuple[str, ...]:
        """The video, and the sensor streams its heads read."""
        return ("video", *self.sensor_names)
    def _build_model(self, with_weights: bool) -> ClipClassifier:
        c = self.config
        torch.manual_seed(int(c["seed"]))
        return ClipClassifier(self.heads, self.outcomes.n_outputs, self.sensor_channels, c["model"], int(c["width"]),
                              c["weights"] if with_weights else None, float(c["dropout"]))

    def _require_model(self) -> ClipClassifier:
        if self.model is None:
            raise PluginError(f"{self.instance_name}: the video classifier is not trained (run taskmon fit)")
        return self.model

    # -- preparing trials ------------------------------------------------------------------
    def prepare(self, trial: Trial) -> PreparedTrial:
        return prepare_trial(trial, self.rois, int(self.config["size"]), int(self.config["buffer_side"]),
                             bool(self.config["crop"]), self.sensor_names)

    def examples_of(self, prepared: Sequence[PreparedTrial], trials: Sequence[Trial]) -> list[Example]:
        """Training clips: one per trial, or one per relevant action run with its adjusted label."""
        examples = []
        for i, (p, trial) in enumerate(zip(prepared, trials)):
            defects = trial.labels.extra.get("defects", []) if isinstance(trial.labels.extra, dict) else []
            if self.sampler.mode != "single_action":
                examples.append(Example(i, self.outcomes.target(p.outcome, defects), i))
                continue
            onset = action_onset(trial, self.task, p.onset)
            for clip in sampling.single_action_clips(p.actions, self.sampler.relevant_ids, self.sampler.n_frames):
                label = outcome_at(p.outcome, onset, clip.end)
                examples.append(Example(i, self.outcomes.target(label, defects if label else ()), i,
                                        (clip.start, clip.end)))
        return examples

    def _clip_indices(self, p: PreparedTrial, example: Example, rng: np.random.Generator | None) -> np.ndarray:
        if example.segment is not None:
            start, end = example.segment
            frames = np.arange(start, end + 1, dtype=np.int64)
            offset = 0 if rng is None else int(rng.integers(0, min(self.sampler.jitter, len(frames) - 1) + 1))
            return sampling.equidistant(frames, self.sampler.n_frames, offset)
        if rng is None:
            return sampling.test_clip(self.sampler, p.actions, p.n_frames)
        return sampling.training_clip(self.sampler, p.actions, p.n_frames, rng)

    # -- learning ----------------------------------------------------------------------------
    def fit(self, trials: Sequence[Trial], progress: ProgressCallback | None = None) -> None:
        usable = [t for t in trials if t.frames is not None and t.labels.outcome is not None]
        if not usable:
            raise TrialError(f"{self.instance_name}: no trial with video and an outcome label to learn from")
        c = self.config
        prepared = [self.prepare(t) for t in usable]
        self.sensor_channels = {s: int(prepared[0].sensors[s].shape[1]) for s in self.sensor_names}
        examples = self.examples_of(prepared, usable)
        groups = [e.group for e in examples]
        labels = [int(p.outcome or 0) for p in (prepared[g] for g in groups)]
        if len(usable) >= 5 and float(c["val_fraction"]) > 0:
            train_groups, val_groups = split_groups(groups, labels, float(c["val_fraction"]), int(c["seed"]))
        else:
            train_groups, val_groups = set(groups), set()
        train = [e for e in examples if e.group in train_groups]
        val = [e for e in examples if e.group in val_groups]
        self.norm = SensorNorm.fit([prepared[g] for g in sorted(train_groups)], self.sensor_names)
        self.model = self._build_model(with_weights=True)
        settings = TrainSettings(epochs=int(c["epochs"]), batch_size=int(c["batch_size"]), lr=float(c["lr"]),
                                 weight_decay=float(c["weight_decay"]), patience=int(c["patience"]),
                                 seed=int(c["seed"]), threads=c["threads"], show_progress=bool(c["progress"]),
                                 balance=bool(c["balance"]))
        criterion = loss_function(self.outcomes.loss, [e.target for e in train], settings.balance)

        def make_inputs(example: Example, rng: np.random.Generator | None) -> dict[str, torch.Tensor]:
            p = prepared[example.trial]
            return clip_inputs(p, self._clip_indices(p, example, rng), self.streams, self.norm)

        self.train_result = train_classifier(self.model, train, val, make_inputs, criterion, settings, progress)
        self.fitted = True

    # -- predicting ------------------------------------------------------------------------------
    @torch.no_grad()
    def clip_logits(self, prepared: PreparedTrial, clips: Sequence[np.ndarray]) -> np.ndarray:
        """(K, outputs) logits of K clips, the heads' logits summed (late fusion)."""
        model = self._require_model()
        model.eval()
        inputs = [clip_inputs(prepared, idx, self.streams, self.norm) for idx in clips]
        batch = {k: torch.stack([x[k] for x in inputs]) for k in inputs[0]}
        return model(batch).sum(dim=0).numpy()

    def _verdict(self, logits: np.ndarray, clips: list[np.ndarray]) -> ClipVerdict:
        probs = self.outcomes.probabilities(logits)
        return self._verdict_of_probs(probs, clips)

    def _verdict_of_probs(self, probs: np.ndarray, clips: list[np.ndarray]) -> ClipVerdict:
        t = float(self.config["decision_threshold"])
        mode = self.outcomes.verdict(probs, t) or self.outcomes.likeliest(probs)
        return ClipVerdict(probs, self.outcomes.failure_score(probs), mode, clips)

    def action_verdict(self, prepared: PreparedTrial, start: int, end: int) -> ClipVerdict:
        """Verdict on the clip of one action run (frames start..end of the prepared trial)."""
        clip = sampling.equidistant(np.arange(start, end + 1), self.sampler.n_frames)
        return self._verdict(self.clip_logits(prepared, [clip])[0], [clip])

    def trial_verdict(self, prepared: PreparedTrial) -> ClipVerdict | None:
        """Verdict on a whole trial: mean logits over test-time clips, or Eq. 6.1 over action clips."""
        if self.sampler.mode == "single_action":
            clips = sampling.single_action_clips(prepared.actions, self.sampler.relevant_ids, self.sampler.n_frames)
            if not clips:
                return None
            per_action = [self.action_verdict(prepared, c.start, c.end) for c in clips]
            probs = self.outcomes.aggregate([v.probabilities for v in per_action],
                                            float(self.config["decision_threshold"]))
            return self._verdict_of_probs(probs, [c.indices for c in clips])
        clips = sampling.test_time_clips(self.sampler, prepared.actions, prepared.n_frames,
                                         self.config["test_augmentation"])
        logits = self.clip_logits(prepared, clips).mean(axis=0)
        return self._verdict(logits, clips)

    def predict_trial(self, trial: Trial) -> ClipVerdict | None:
        return self.trial_verdict(self.prepare(trial))

    # -- monitoring ---------------------------------------------------------------------------------
    def reset(self) -> None:
        self._buffer: list[_Buffered] = []
        self._scale: float | None = None
        self._source_width: int | None = None
        self._action_probs: list[np.ndarray] = []
        self._trial_cache: tuple[int, ClipVerdict | None] | None = None

    def score_frame(self, context: FrameContext) -> Score | None:
        """Keep the frame for the clip verdicts; no per-frame opinion."""
        frame = context.frame
        if frame is None:
            return None
        if self._scale is None:
            self._scale = buffer_scale(frame.shape[1], frame.shape[0], int(self.config["buffer_side"]))
            self._source_width = int(frame.shape[1])
        obs = context.observation
        sensors = {}
        for name in self.sensor_names:
            value = obs.value_of(SENSOR_STREAMS[name])
            row = np.atleast_1d(np.asarray(value if value is not None else np.nan, dtype=np.float32))
            sensors[name] = np.nan_to_num(row, nan=0.0)
        boxes = {k: np.asarray(v, dtype=np.float64) for k, v in obs.object_boxes.items()}
        self._buffer.append(_Buffered(context.index, context.time, context.action.id, downscale(frame, self._scale),
                                      boxes, sensors))
        return None

    def _prepared_from(self, items: Sequence[_Buffered]) -> PreparedTrial:
        actions = np.array([-1 if b.action_id is None else b.action_id for b in items], dtype=np.int64)
        names = set().union(*(b.boxes.keys() for b in items)) if items else set()
        boxes = {n: np.stack([b.boxes.get(n, np.full(4, np.nan)) for b in items]) for n in names}
        crops, crop_boxes, _ = prepare_frames([b.frame for b in items], actions, self.rois, boxes,
                                              int(self.config["size"]), int(self.config["buffer_side"]),
                                              bool(self.config["crop"]), self._source_width)
        sensors = {n: np.stack([b.sensors[n] for b in items]) for n in self.sensor_names}
        return PreparedTrial("monitor", crops, actions, crop_boxes, sensors)

    def action_ended(self, action: ActionState, context: FrameContext) -> Score | None:
        self._report_dir = context.artifacts_dir if context is not None else None
        if self.model is None or action.id is None or action.id not in self.sampler.relevant_ids:
            return None
        if self.sampler.mode == "single_action":
            items = [b for b in self._buffer if b.action_id == action.id and b.time >= action.start_time - 1e-9]
            if not items:
                return None
            prepared = self._prepared_from(items)
            verdict = self.action_verdict(prepared, 0, len(items) - 1)
            self._action_probs.append(verdict.probabilities)
            return self._score(verdict, prepared, items, action.name)
        if action.id != self._last_relevant_action():
            return None
        return self._trial_score(action.name)

    def _last_relevant_action(self) -> int | None:
        """The relevant action that comes last in the task's order: after it the clip is complete."""
        order = [a.id for a in self.task.actions if a.id in self.sampler.relevant_ids]
        return order[-1] if order else None

    def trial_ended(self, context: FrameContext | None) -> Score | None:
        self._report_dir = context.artifacts_dir if context is not None else None
        if self.model is None or not self._buffer:
            return None
        if self.sampler.mode == "single_action" and self._action_probs:
            probs = self.outcomes.aggregate(self._action_probs, float(self.config["decision_threshold"]))
            verdict = self._verdict_of_probs(probs, [])
            return self._score(verdict, None, self._buffer, None)
        return self._trial_score(None)

    def _trial_score(self, action_name: str | None) -> Score | None:
        if self._trial_cache is None or self._trial_cache[0] != len(self._buffer):
            prepared = self._prepared_from(self._buffer)
            self._trial_cache = (len(self._buffer), self.trial_verdict(prepared))
            self._trial_prepared = prepared
        verdict = self._trial_cache[1]
        if verdict is None:
            return None
        return self._score(verdict, self._trial_prepared, self._buffer, action_name)

    def _score(self, verdict: ClipVerdict, prepared: PreparedTrial | None, items: Sequence[_Buffered],
               action_name: str | None) -> Score:
        probs = dict(zip(self._output_names(), (float(p) for p in verdict.probabilities)))
        what = f"the {action_name} clip" if action_name else "the trial's clips"
        if verdict.value >= float(self.config["decision_threshold"]) and verdict.failure_mode:
            evidence = f"video classifier: {what} look like {verdict.failure_mode} (p = {verdict.value:.2f})"
        else:
            evidence = f"video classifier: {what} look nominal (failure p = {verdict.value:.2f})"
        details = ScoreDetails(extras={"probabilities": probs,
                                       "frames": [[int(items[i].index) for i in clip] for clip in verdict.indices]})
        if prepared is not None and verdict.indices:
            details.artifacts = self._write_sheets(prepared, items, verdict.indices[0], action_name)
        return Score(value=verdict.value, evidence=evidence, failure_mode=verdict.failure_mode, details=details)

    def _output_names(self) -> list[str]:
        names = list(self.outcomes.names)
        return ["nominal", *names] if self.outcomes.loss == "multiclass" else names

    def _write_sheets(self, prepared: PreparedTrial, items: Sequence[_Buffered], clip: np.ndarray,
                      action_name: str | None) -> list[dict[str, Any]]:
        folder = self.artifacts_dir or getattr(self, "_report_dir", None) or (Path(os.environ["TASKMON_ARTIFACTS_DIR"])
                                        if os.environ.get("TASKMON_ARTIFACTS_DIR") else None)
        if folder is None:
            return []
        frames = frames_with_boxes([items[i].frame for i in clip], [prepared.boxes[i] for i in clip])
        labels = [str(items[i].index) for i in clip]
        stem = f"{self.instance_name}_{action_name or 'trial'}_{items[int(clip[0])].index}"
        frames_path = write_jpeg(folder / f"{stem}_frames.jpg", contact_sheet(frames, labels=labels))
        crops_path = write_jpeg(folder / f"{stem}_crops.jpg",
                                contact_sheet([prepared.frames[i] for i in clip], tile=int(self.config["size"])))
        what = action_name or "trial"
        return [
            {"kind": "classifier_frames", "path": str(frames_path), "action": action_name,
             "caption": f"{self.instance_name}: frames sampled for the {what} verdict (crop box in yellow)"},
            {"kind": "classifier_crops", "path": str(crops_path), "action": action_name,
             "caption": f"{self.instance_name}: crops the classifier saw for the {what} verdict"},
        ]

    # -- calibration ------------------------------------------------------------------------------
    def calibrate(self, nominal_trials: Sequence[Trial], target_fpr: float = DEFAULT_TARGET_FPR) -> Calibration:
        """Thresholds on clip verdicts of nominal trials, never below the decision threshold.

        The network already has a decision boundary (p = 0.5); nominal trials
        can only raise the threshold (when they score high), so a handful of
        nominal validation trials cannot make the classifier more sensitive
        than it was trained to be.
        """
        decision = float(self.config["decision_threshold"])
        trial_values: list[float] = []
        per_action: dict[int, list[float]] = {}
        for trial in nominal_trials:
            if trial.frames is None:
                continue
            prepared = self.prepare(trial)
            verdict = self.trial_verdict(prepared)
            if verdict is not None:
                trial_values.append(verdict.value)
            if self.sampler.mode == "single_action":
                for clip in sampling.single_action_clips(prepared.actions, self.sampler.relevant_ids,
                                                         self.sampler.n_frames):
                    per_action.setdefault(clip.action_id, []).append(
                        self.action_verdict(prepared, clip.start, clip.end).value)
        default = _floor_threshold(trial_values, target_fpr, decision)
        calibration = Calibration(default=default, target_fpr=target_fpr)
        if self.sampler.mode == "single_action":
            calibration.per_action = {a: _floor_threshold(v, target_fpr, decision) for a, v in per_action.items()}
        else:
            calibration.per_action = {a: default for a in self.sampler.relevant_ids}
        self.calibration = calibration
        return calibration

    # -- evaluation -------------------------------------------------------------------------------------
    def evaluate(self, trials: Sequence[Trial]) -> dict[str, Any]:
        """Per-failure-mode recall / FPR / F1 (multi-label) and outcome accuracy (multi-class)."""
        from taskmon.metrics.classification import classification_report

        true, pred, scores = [], [], []
        for trial in trials:
            if trial.frames is None or trial.labels.outcome is None:
                continue
            verdict = self.predict_trial(trial)
            if verdict is None:
                continue
            defects = trial.labels.extra.get("defects", []) if isinstance(trial.labels.extra, dict) else []
            truth = self.outcomes.target(trial.labels.outcome, defects)
            true.append(self.outcomes.mode_probabilities(truth) > 0.5)
            asserted = set(self.outcomes.predicted(verdict.probabilities, float(self.config["decision_threshold"])))
            pred.append(np.array([n in asserted for n in self.outcomes.names]))
            scores.append(self.outcomes.mode_probabilities(verdict.probabilities))
        if not true:
            return {}
        return {"classification": classification_report(np.array(true), np.array(pred), list(self.outcomes.names),
                                                        scores=np.array(scores), priority=self.outcomes.priority)}

    # -- persistence ----------------------------------------------------------------------------------
    def state_tensors(self) -> dict[str, np.ndarray]:
        if self.model is None:
            return {}
        out = {f"model.{k}": v.detach().cpu().numpy() for k, v in self.model.state_dict().items()}
        for name in self.norm.mean:
            out[f"norm.mean.{name}"] = self.norm.mean[name]
            out[f"norm.std.{name}"] = self.norm.std[name]
        return out

    def load_state_tensors(self, tensors: Mapping[str, np.ndarray]) -> None:
        self._pending = dict(tensors)

    def extra_state(self) -> dict[str, Any]:
        result = None
        if self.train_result is not None:
            r = self.train_result
            result = {"train_loss": r.train_loss, "val_loss": r.val_loss, "best_epoch": r.best_epoch,
                      "stopped_early": r.stopped_early, "world_size": r.world_size}
        return {"sensor_channels": self.sensor_channels, "outputs": self._output_names(),
                "trained": self.model is not None, "training": result}

    def load_extra_state(self, state: Mapping[str, Any]) -> None:
        self.sensor_channels = {k: int(v) for k, v in dict(state.get("sensor_channels") or {}).items()}
        tensors = self._pending or {}
        self._pending = None
        if not state.get("trained") or not tensors:
            return
        from taskmon.errors import ModelFileError

        self.model = self._build_model(with_weights=False)
        model_state = {k[len("model."):]: torch.from_numpy(np.array(v)) for k, v in tensors.items()
                       if k.startswith("model.")}
        try:
            self.model.load_state_dict(model_state)
        except RuntimeError as exc:
            raise ModelFileError(f"{self.instance_name}: saved weights do not fit the configured model "
                                 f"({str(exc).splitlines()[0]})") from None
        self.model.eval()
        self.norm = SensorNorm(
            mean={k[len("norm.mean."):]: np.asarray(v) for k, v in tensors.items() if k.startswith("norm.mean.")},
            std={k[len("norm.std."):]: np.asarray(v) for k, v in tensors.items() if k.startswith("norm.std.")})


def _floor_threshold(values: Sequence[float], target_fpr: float, floor: float) -> Threshold:
    nominal = Threshold.from_nominal(np.asarray(values, dtype=np.float64), target_fpr)
    threshold = max(floor, nominal.threshold) if len(values) else floor
    median = float(np.median(values)) if len(values) else 0.0
    return Threshold(threshold=threshold, scale=max(threshold - median, 0.05))
