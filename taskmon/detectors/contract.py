"""The detector contract every plugin implements.

The contract follows scikit-learn and PyOD: ``fit`` on trials (nominal
only, unless the detector learns from labelled failures), ``score`` per
frame, ``calibrate`` thresholds on nominal trials at a target false-positive
rate, ``save``/``load`` as safetensors tensors plus a JSON config.

Scores land on one scale so the fusion can vote and the report can compare:
a detector returns a raw :class:`Score` (higher is more anomalous, in its own
units); its :class:`Calibration` maps it affinely so that the median nominal
score is 0 and the threshold is 1 (``normalised >= 1`` is an alarm).
Thresholds may differ per action, because what is normal while carrying a
book is not normal while idle.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from taskmon.detectors.config import DetectorConfig
from taskmon.detectors.frames import FrameContext, needs_frames, replay_trial
from taskmon.detectors.score import (
    DEFAULT_TARGET_FPR,
    Calibration,
    DetectorScore,
    Score,
    ScoreDetails,
    Threshold,
)
from taskmon.errors import ConfigError, ModelFileError
from taskmon.features.cache import FeatureCache
from taskmon.features.config import validate_config
from taskmon.observation import ActionState
from taskmon.saved_models import (
    TENSOR_FILE,
    LearnedState,
    check_type_and_version,
    read_marked_json,
    read_marked_tensors,
    write_marked,
)
from taskmon.task.model import TaskModel
from taskmon.trial.trial import Trial

__all__ = ["CONFIG_FILE", "DEFAULT_TARGET_FPR", "FORMAT", "FORMAT_VERSION", "Calibration", "Detector",
           "DetectorScore", "FrameContext", "ProgressCallback", "Score", "ScoreDetails", "Threshold", "read_detector_meta",
           "read_tensors", "replay"]

FORMAT = "taskmon-detector"
FORMAT_VERSION = 1
CONFIG_FILE = "detector.json"


ProgressCallback = Callable[[int, int], None]


class Detector(LearnedState, ABC):
    """Base class of every detector plugin.

    Subclasses set the class attributes, implement :meth:`score_frame`, and
    usually :meth:`fit`. Learned state that is an array goes through
    :meth:`state_tensors` / :meth:`load_state_tensors` (saved as
    safetensors); small JSON-able state through :meth:`extra_state` /
    :meth:`load_extra_state`. Never pickle.
    """

    #: Entry-point name of the plugin (the ``type`` in the task YAML).
    name: ClassVar[str] = "detector"
    version: ClassVar[str] = "1"
    #: Modalities the detector needs (task YAML vocabulary): the monitor skips it on a frame that lacks one.
    #: An instance that needs fewer for its task says so through :meth:`needed_modalities`; an
    #: instance never overwrites this class attribute.
    modalities: ClassVar[tuple[str, ...]] = ()
    #: Modalities it reads when they are present, and scores without when they are not.
    optional_modalities: ClassVar[tuple[str, ...]] = ()
    #: Shared features it reads from the feature cache.
    features: ClassVar[tuple[str, ...]] = ()
    #: Trains on labelled failures too, not only nominal trials.
    learns_from_failures: ClassVar[bool] = False
    #: An alarm forces the fused score to 1 under binary_threshold fusion (kinematic residuals).
    kinematic: ClassVar[bool] = False
    #: Thresholds are calibrated per action (otherwise one for the whole task).
    per_action_thresholds: ClassVar[bool] = True
    #: Nominal training trials below which its learned statistics are unreliable (per-frame
    #: spreads from a handful of executions flag ordinary variation): ``taskmon fit`` warns,
    #: ``taskmon demo`` leaves the detector out. 0: no such floor.
    recommended_nominal_trials: ClassVar[int] = 0
    #: The settings of ``detectors[i].config`` in the task YAML: defaults, types, descriptions and checks
    #: (``extra="forbid"``: a misspelt key is an error). ``self.config`` is the validated model.
    config_model: ClassVar[type[DetectorConfig]] = DetectorConfig

    def __init__(self, task: TaskModel, config: Mapping[str, Any] | DetectorConfig | None = None,
                 instance_name: str | None = None) -> None:
        self.task = task
        self.instance_name = instance_name or self.name
        self.config = validate_config(self.config_model, config, f"detector {self.name!r}",
                                      f"detectors.{self.instance_name}.config")
        self.calibration: Calibration | None = None
        self.fitted = False
        #: Learned nominal duration per action id (:func:`taskmon.tracking.durations.expected_durations`),
        #: set by the fit pipeline before ``fit`` and by ``load_models`` from models.json; every replay of
        #: a trial gives the action tracker these, so ``ActionState.progress`` is the same while fitting,
        #: calibrating and monitoring. Empty: progress from the YAML's duration bounds.
        self.expected_durations: dict[int, float] = {}

    # -- configuration ------------------------------------------------------------
    @classmethod
    def default_config(cls) -> dict[str, Any]:
        """The defaults of :attr:`config_model` as a plain dict (declare defaults there, not here)."""
        return cls.config_model().model_dump()

    def needed_modalities(self) -> tuple[str, ...]:
        """Modalities this instance cannot score without (the class's ``modalities`` unless its task
        needs fewer); the monitor skips the detector on a frame that lacks one of them."""
        return tuple(self.modalities)

    def signature_names(self) -> frozenset[str]:
        """Names this detector can put on an alarm for its task, which failure-mode ``signatures`` may use.

        Its instance name, plus every violation or check name its scores may
        carry (:meth:`ScoreDetails.names`). The default is the instance name;
        a detector that names its checks (the expectations, the motion
        expectation's regions) lists them, so a signature can be checked
        against the task before anything runs.
        """
        return frozenset({self.instance_name})

    # -- learning -------------------------------------------------------------------
    def fit(self, trials: Sequence[Trial], progress: ProgressCallback | None = None) -> None:
        """Learn from trials (nominal only unless ``learns_from_failures``)."""
        self.fitted = True

    def reset(self) -> None:
        """A new trial starts: forget per-trial state."""

    # -- scoring --------------------------------------------------------------------
    @abstractmethod
    def score_frame(self, context: FrameContext) -> Score | float | None:
        """Raw score of the current frame (higher is more anomalous); None for no opinion."""

    def action_ended(self, action: ActionState, context: FrameContext) -> Score | None:
        """Called when an action ends (clip classifiers give their verdict here)."""
        return None

    def trial_ended(self, context: FrameContext | None) -> Score | None:
        """Called when the trial ends."""
        return None

    def calibrated(self, raw: Score | float | None, action_id: int | None) -> DetectorScore | None:
        """Put a raw score on the common scale with this detector's calibration."""
        if raw is None:
            return None
        score = raw if isinstance(raw, Score) else Score(value=float(raw))
        threshold = (self.calibration or Calibration(Threshold(1.0, 1.0))).for_action(
            action_id if self.per_action_thresholds else None)
        normalised = threshold.normalise(score.value)
        return DetectorScore(detector=self.instance_name, value=float(score.value), normalised=normalised,
                             threshold=threshold.threshold, alarm=bool(normalised >= 1.0),
                             evidence=score.evidence, failure_mode=score.failure_mode, details=score.details)

    def score(self, context: FrameContext) -> DetectorScore | None:
        return self.calibrated(self.score_frame(context), context.action.id)

    # -- calibration ------------------------------------------------------------------
    def calibrate(self, nominal_trials: Sequence[Trial], target_fpr: float = DEFAULT_TARGET_FPR) -> Calibration:
        """Thresholds at the (1 - target_fpr) quantile of nominal frame scores, per action."""
        values: list[float] = []
        by_action: dict[int, list[float]] = {}
        for trial in nominal_trials:
            for action_id, raw in replay(self, trial):
                if raw is None:
                    continue
                value = raw.value if isinstance(raw, Score) else float(raw)
                values.append(value)
                if action_id is not None:
                    by_action.setdefault(action_id, []).append(value)
        calibration = Calibration(default=Threshold.from_nominal(np.array(values), target_fpr),
                                  target_fpr=target_fpr)
        if self.per_action_thresholds:
            calibration.per_action = {a: Threshold.from_nominal(np.array(v), target_fpr)
                                      for a, v in by_action.items() if len(v) >= 5}
        self.calibration = calibration
        return calibration

    # -- evaluation -----------------------------------------------------------------------
    def evaluate(self, trials: Sequence[Trial]) -> dict[str, Any]:
        """Detector-specific metrics on labelled trials, added to ``taskmon eval``'s metrics.json.

        Frame-level AUC, trial-level F1 and detection delay are computed by
        ``taskmon eval`` for every detector from its scores; override this
        for what only the detector knows how to measure (per-class F1 of a
        classifier, segmental F1 of a segmentation net).
        """
        return {}

    # -- persistence --------------------------------------------------------------------
    def save(self, folder: str | Path) -> Path:
        """Write ``folder/detector.json`` and ``folder/tensors.safetensors``."""
        meta = {
            "format_version": FORMAT_VERSION,
            "type": self.name,
            "version": self.version,
            "instance_name": self.instance_name,
            "task": self.task.task,
            "config": self.config.model_dump(mode="json"),
            "fitted": self.fitted,
            "calibration": self.calibration.to_json() if self.calibration else None,
            "state": self.extra_state(),
        }
        return write_marked(folder, CONFIG_FILE, FORMAT, meta, self.state_tensors())

    @classmethod
    def load(cls, folder: str | Path, task: TaskModel) -> Detector:
        """Load a detector saved by :meth:`save`; refuse files taskmon did not write."""
        folder = Path(folder)
        meta = read_detector_meta(folder)
        check_type_and_version(meta, folder / CONFIG_FILE, cls.name, cls.version, "detector")
        if meta.get("task") is not None and meta["task"] != task.task:
            raise ModelFileError(f"{folder / CONFIG_FILE}: task: fitted for task {meta.get('task')!r}, "
                                 f"not for task {task.task!r}; refit it for this task")
        try:
            detector = cls(task, meta.get("config") or {}, instance_name=meta.get("instance_name"))
        except ConfigError as exc:  # the saved config no longer validates: name the file and the setting
            prefix = f"detectors.{meta.get('instance_name') or cls.name}."
            problems = "; ".join(f"{(p.field or 'config').removeprefix(prefix)}: {p.message}"
                                 for p in exc.problems) or str(exc)
            raise ModelFileError(f"{folder / CONFIG_FILE}: {problems}") from None
        except (TypeError, ValueError, KeyError, AttributeError, IndexError) as exc:  # valid, but unusable
            raise ModelFileError(f"{folder / CONFIG_FILE}: config: a value the {cls.name} detector cannot use "
                                 f"({type(exc).__name__}: {exc}); refit it or fix the file") from None
        detector.fitted = bool(meta.get("fitted", True))
        if meta.get("calibration"):
            try:
                detector.calibration = Calibration.from_json(meta["calibration"])
            except (KeyError, TypeError, ValueError) as exc:
                raise ModelFileError(f"{folder / CONFIG_FILE}: malformed calibration ({exc})") from None
        tensors = read_tensors(folder)
        try:
            detector.load_state_tensors(tensors)
        except KeyError as exc:  # a damaged header renamed a tensor
            raise ModelFileError(f"{folder / TENSOR_FILE}: tensor {exc.args[0]!r} is missing "
                                 f"(the file holds {', '.join(sorted(tensors)) or 'none'})") from None
        except Exception as exc:  # noqa: BLE001 - whatever a plugin's loader raises, the file is what is wrong
            raise _model_file_error(folder / TENSOR_FILE, exc) from None
        try:
            detector.load_extra_state(meta.get("state") or {})
        except Exception as exc:  # noqa: BLE001 - the saved state (and the tensors it indexes) does not fit
            raise _model_file_error(folder / CONFIG_FILE, exc, also=folder / TENSOR_FILE) from None
        return detector


def _model_file_error(path: Path, exc: Exception, also: Path | None = None) -> ModelFileError:
    """A plugin's load error as a one-line ModelFileError naming the file (once, also when the plugin named it)."""
    reason = str(exc) if isinstance(exc, ModelFileError) else f"{type(exc).__name__}: {exc}"
    if str(path) in reason or (also is not None and str(also) in reason):
        return ModelFileError(reason)
    for file in (path, also):  # a plugin that names the file by its name alone ("tensors.safetensors: ...")
        if file is not None and reason.startswith(f"{file.name}: "):
            return ModelFileError(f"{file}{reason[len(file.name):]}")
    where = f"{path}" + (f" (with {also.name})" if also is not None else "")
    return ModelFileError(f"{where}: saved state does not fit the detector ({reason}); refit it")


def read_detector_meta(folder: Path) -> dict[str, Any]:
    return read_marked_json(Path(folder) / CONFIG_FILE, FORMAT, FORMAT_VERSION, "detector")


def read_tensors(folder: Path) -> dict[str, np.ndarray]:
    """The detector's saved tensors; a corrupt or truncated file, or a NaN / Inf tensor, is a ModelFileError."""
    return read_marked_tensors(Path(folder), FORMAT)


def replay(detector: Detector, trial: Trial, cache: FeatureCache | None = None,
           with_frames: bool | None = None) -> Iterable[tuple[int | None, Score | float | None]]:
    """Feed a recorded trial through one detector; yield (action id, raw score) per frame.

    Used by calibration and by detectors that need their own scores on
    training trials: :func:`~taskmon.detectors.frames.replay_trial` with the
    detector's features, its reset, and its learned action durations.
    """
    frames = needs_frames([detector]) if with_frames is None else with_frames
    for context in replay_trial(detector.task, trial, features=detector.features, cache=cache,
                                expected_durations=detector.expected_durations, with_frames=frames,
                                on_start=detector.reset):
        yield context.action.id, detector.score_frame(context)
