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

import logging
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from taskmon.detectors.config import DetectorConfig
from taskmon.detectors.fitted import fit_detector
from taskmon.detectors.frames import FrameContext, needs_frames, replay_trial
from taskmon.detectors.score import (
    DEFAULT_TARGET_FPR,
    EMPIRICAL_ALARMS,
    Calibration,
    DetectorScore,
    Score,
    ScoreDetails,
    Threshold,
    TrialLevel,
    allowed_alarms,
    fpr_upper_bound,
    needed_trials,
    tail_level,
    trial_level,
    windowed_max,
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

__all__ = ["CONFIG_FILE", "DEFAULT_CALIBRATION_FOLDS", "DEFAULT_TARGET_FPR", "TrialScores", "frame_calibration",
           "resolve_trial_level", "trial_calibration", "trial_maxima", "FORMAT", "FORMAT_VERSION", "Calibration", "Detector",
           "DetectorScore", "FrameContext", "ProgressCallback", "Score", "ScoreDetails", "Threshold", "read_detector_meta",
           "read_tensors", "replay"]

log = logging.getLogger(__name__)

FORMAT = "taskmon-detector"
FORMAT_VERSION = 1
CONFIG_FILE = "detector.json"


ProgressCallback = Callable[[int, int], None]

#: Folds of out-of-fold scoring of the training trials in trial-level calibration (a detector's config
#: ``calibration_folds`` overrides it).
DEFAULT_CALIBRATION_FOLDS = 5


class TrialScores:
    """One nominal trial's raw frame scores as calibration sees them: times, action ids, values (NaN: none)."""

    __slots__ = ("action_ids", "name", "out_of_fold", "times", "trial_id", "values")

    def __init__(self, trial: Trial, times: Sequence[float], action_ids: Sequence[int | None],
                 values: Sequence[float], out_of_fold: bool = False) -> None:
        self.name = trial.name
        self.trial_id = id(trial)  # which Trial object it scored (a trial given twice is scored once)
        self.times = np.asarray(times, dtype=np.float64)
        self.action_ids = np.asarray([-1 if a is None else int(a) for a in action_ids], dtype=np.int64)
        self.values = np.asarray(values, dtype=np.float64)
        self.out_of_fold = out_of_fold

    def normalised(self, calibration: Calibration, per_action: bool) -> np.ndarray:
        """The frames' scores on the common scale (1 at the threshold)."""
        out = np.full(len(self.values), np.nan)
        for i, (a, v) in enumerate(zip(self.action_ids, self.values)):
            if math.isfinite(v):
                out[i] = calibration.for_action(int(a) if per_action and a >= 0 else None).normalise(float(v))
        return out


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
        #: Raw scores of the nominal trials the last :meth:`calibrate` used (out of fold where it folded).
        self.calibration_scores: list[TrialScores] = []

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

    def fit_is_reproducible(self) -> bool:
        """The fit is a pure function of the trials, the config, the task and the code (fixed seeds, fixed
        thread counts, not cut short by a time budget): asked before the fit (may its state come from the
        disk cache?) and after it (may the state go there?). Default False; a detector whose training
        is expensive and deterministic returns True (:mod:`taskmon.detectors.fitted`)."""
        return False

    def fitted_state(self) -> dict[str, Any]:
        """What the disk cache keeps of a reproducible fit (:mod:`taskmon.detectors.fitted`): the saved state.

        Override (with :meth:`restore_fitted_state`) to add what calibration
        right after ``fit`` reads besides it, such as the training trials'
        frame statistics for out-of-fold scoring."""
        return {"tensors": self.state_tensors(), "state": self.extra_state()}

    def restore_fitted_state(self, state: Mapping[str, Any], trials: Sequence[Trial]) -> None:
        """Become fitted on ``trials`` from what :meth:`fitted_state` gave after fitting on them."""
        self.load_state_tensors(state["tensors"])
        self.load_extra_state(state["state"])

    def reset(self) -> None:
        """A new trial starts: forget per-trial state."""

    def fit_summary(self) -> dict[str, Any]:
        """What ``taskmon fit`` should report of this fit (models.json ``fit.detectors.<name>.summary``)."""
        return {}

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
    def calibrate(self, nominal_trials: Sequence[Trial], target_fpr: float = DEFAULT_TARGET_FPR, *,
                  target_trial_fpr: float | None = None, training_trials: Sequence[Trial] = (),
                  window_s: float | None = None) -> Calibration:
        """Thresholds from nominal trials: a frame quantile, then optionally a trial-level false-alarm rate.

        Frame mode (``target_trial_fpr`` None): the (1 - target_fpr)
        quantile of nominal frame scores, per action. Trial mode: that
        threshold is then scaled (:meth:`Threshold.scaled`, the same factor
        for every action) so that at most ``target_trial_fpr`` of the nominal
        trials reach it anywhere, on the maximum over each trial of the score
        kept for ``window_s`` seconds (default ``fusion.min_duration_s``).
        The trials are ``nominal_trials`` plus, in trial mode, the
        ``training_trials`` scored out of fold (:meth:`out_of_fold_scores`).
        Subclasses produce raw scores only; the scores of the trials used are
        kept in :attr:`calibration_scores` for the fused calibration of
        ``taskmon fit``.
        """
        folds = int(getattr(self.config, "calibration_folds", DEFAULT_CALIBRATION_FOLDS))
        use_folds = target_trial_fpr is not None or hasattr(self.config, "calibration_folds")
        scored: list[TrialScores] = []
        covered: set[int] = set()
        if use_folds:
            oof = self.out_of_fold_scores(training_trials, folds)
            if oof is not None:
                scored.extend(oof)
                covered = {s.trial_id for s in oof}
        scored.extend(self.trial_scores(t) for t in nominal_trials if id(t) not in covered)
        calibration = frame_calibration(scored, target_fpr, self.per_action_thresholds)
        if target_trial_fpr is not None:
            window = float(self.task.fusion.min_duration() if window_s is None else window_s)
            calibration = trial_calibration(calibration, scored, target_trial_fpr, self.per_action_thresholds,
                                            window, self.instance_name)
        self.calibration = calibration
        self.calibration_scores = scored
        return calibration

    def trial_scores(self, trial: Trial, out_of_fold: bool = False) -> TrialScores:
        """This detector's raw scores of every frame of a recorded trial (:func:`replay_trial`)."""
        times: list[float] = []
        ids: list[int | None] = []
        values: list[float] = []
        frames = needs_frames([self])
        for context in replay_trial(self.task, trial, features=self.features,
                                    expected_durations=self.expected_durations, with_frames=frames,
                                    on_start=self.reset):
            raw = self.score_frame(context)
            times.append(float(context.time))
            ids.append(context.action.id)
            values.append(float("nan") if raw is None else raw.value if isinstance(raw, Score) else float(raw))
        return TrialScores(trial, times, ids, values, out_of_fold=out_of_fold)

    def out_of_fold_scores(self, training_trials: Sequence[Trial], folds: int) -> list[TrialScores] | None:
        """Scores of the training trials, each by a copy of this detector fitted without its fold; None: not done.

        ``folds`` copies are fitted (each on the other folds' trials) and
        score their held-out fold, so every training trial gets the score of
        an execution the statistics have not seen. Needs twice as many
        trials as folds (fewer would make each fold's statistics much noisier
        than the final ones). A detector that learns nothing (no ``fit`` of
        its own) scores them as they are; a detector that learns from
        failures is not folded. Override for a cheaper way (the motion
        expectation replays statistics it recorded while fitting).
        """
        trials = list(training_trials)
        if not trials:
            return None
        if type(self).fit is Detector.fit:
            return [self.trial_scores(t, out_of_fold=True) for t in trials]
        if self.learns_from_failures or folds < 2 or len(trials) < 2 * folds:
            return None
        out: list[TrialScores] = []
        for k in range(folds):
            copy = type(self)(self.task, self.config.model_dump(), instance_name=self.instance_name)
            copy.expected_durations = dict(self.expected_durations)
            fit_detector(copy, [t for i, t in enumerate(trials) if i % folds != k])
            out.extend(copy.trial_scores(trials[i], out_of_fold=True) for i in range(k, len(trials), folds))
        return out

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


def frame_calibration(scored: Sequence[TrialScores], target_fpr: float, per_action: bool) -> Calibration:
    """Thresholds at the (1 - target_fpr) quantile of the nominal frame scores (per action, >= 5 frames)."""
    values = np.concatenate([s.values for s in scored]) if scored else np.zeros(0)
    ids = np.concatenate([s.action_ids for s in scored]) if scored else np.zeros(0, dtype=np.int64)
    keep = np.isfinite(values)
    values, ids = values[keep], ids[keep]
    calibration = Calibration(default=Threshold.from_nominal(values, target_fpr), target_fpr=target_fpr)
    if per_action:
        calibration.per_action = {int(a): Threshold.from_nominal(values[ids == a], target_fpr)
                                  for a in np.unique(ids) if a >= 0 and int(np.sum(ids == a)) >= 5}
    return calibration


def trial_maxima(scored: Sequence[TrialScores], calibration: Calibration, per_action: bool,
                 window_s: float) -> np.ndarray:
    """Per nominal trial, the highest normalised level an alarm of ``window_s`` reaches (:func:`windowed_max`)."""
    return np.array([windowed_max(s.times, s.normalised(calibration, per_action), s.action_ids, window_s)
                     for s in scored])


def resolve_trial_level(maxima: np.ndarray, target_trial_fpr: float, window_s: float, what: str,
                        out_of_fold: int = 0, allowed: int | None = None,
                        resolved: bool | None = None, tail_p: float | None = None) -> TrialLevel:
    """The level that meets ``target_trial_fpr`` on these trial maxima, with its uncertainty and warning.

    The order statistic (:func:`trial_level`); when fewer than
    :data:`EMPIRICAL_ALARMS` calibration alarms are allowed, the level is the
    higher of that and a tail model's predictive level at ``tail_p`` (default
    the target; :func:`tail_level`: log-normal and Gumbel fitted to the
    maxima), since one order statistic of a few tens of maxima scatters as
    much as the rate it aims at. A maximum of -inf (a trial too short for the
    window) counts as a quiet trial; NaN (no opinion) is left out.
    """
    finite = np.asarray(maxima, dtype=np.float64)
    n = int(np.sum(np.isfinite(finite) | np.isneginf(finite)))
    if allowed is None:
        allowed, resolved = allowed_alarms(target_trial_fpr, n)
    # a quiet trial sits at the bottom of the ordering, below every finite maximum
    floor = float(np.min(finite[np.isfinite(finite)])) - 1.0 if np.isfinite(finite).any() else 0.0
    level, allowed, resolved = trial_level(np.where(np.isneginf(finite), floor, finite), target_trial_fpr, allowed,
                                           resolved)
    level = max(level, 1e-6)
    order_level, method, tail, tail_record, extrapolated = None, "order", None, None, False
    p = float(target_trial_fpr if tail_p is None else tail_p)
    if n and allowed < EMPIRICAL_ALARMS and p > 0:
        order_level = level
        tail = tail_level(finite, p, allowed)
        if tail is not None:
            tail_record = {**tail.to_json(), "tail_p": round(p, 6)}
            extrapolated = p < 1.0 / (n + 1)
            if not tail.own_floor and tail.level > level:  # floored: the order statistic decides, as it was
                level, method = tail.level, "tail"
    alarmed = int(np.sum(finite[np.isfinite(finite)] >= level))
    warnings = []
    largest = float(np.max(finite[np.isfinite(finite)])) if np.isfinite(finite).any() else float("nan")
    said = (f"the threshold extrapolates a {tail.tail} tail of their maxima to tail probability {p:.2g} (level "
            f"{level:.3g}, {level / largest:.2f} times the largest nominal maximum), so the target rests on the "
            f"model more than on the trials") if tail is not None and method == "tail" and largest > 0 else None
    if n == 0:
        warnings.append(f"{what}: no nominal trial gave a score; the threshold is left at its frame quantile")
    elif not resolved:
        needed = needed_trials(target_trial_fpr)
        warnings.append(f"{what}: a trial false-alarm rate of {target_trial_fpr:g} cannot be resolved with {n} "
                        f"nominal calibration trials" + (f" ({needed} or more are needed)" if needed else "")
                        + ("; " + said if said else
                           f"; the threshold is above the largest nominal maximum, which a new nominal trial exceeds "
                           f"with probability about {1.0 / (n + 1):.2g} (95% upper bound {fpr_upper_bound(0, n):.2g})"))
    elif extrapolated and said:
        warnings.append(f"{what}: with {n} nominal calibration trials {said}")
    if tail is not None and method == "tail" and tail.largest_tail_p < 0.05 / n:
        warnings.append(f"{what}: the largest nominal trial maximum lies further out than a log-normal tail fitted to "
                        f"{n} trials puts it (tail probability {tail.largest_tail_p:.2g}); false alarms on new trials "
                        f"may exceed the model's")
    return TrialLevel(target_trial_fpr=float(target_trial_fpr), trials=n, level=float(level),
                      allowed_alarms=allowed, alarmed=alarmed, resolved=resolved,
                      fpr_upper_95=round(fpr_upper_bound(alarmed, n), 4) if n else 1.0,
                      out_of_fold=out_of_fold, window_s=float(window_s), warning="; ".join(warnings) or None,
                      method=method, order_level=None if order_level is None else float(order_level),
                      tail=tail_record, extrapolated=extrapolated)


def trial_calibration(calibration: Calibration, scored: Sequence[TrialScores], target_trial_fpr: float,
                      per_action: bool, window_s: float, what: str) -> Calibration:
    """The frame calibration scaled so that at most ``target_trial_fpr`` of the scored trials alarm."""
    if not 0.0 <= target_trial_fpr < 1.0:
        raise ConfigError(f"{what}: target_trial_fpr must be in [0, 1), got {target_trial_fpr}")
    maxima = trial_maxima(scored, calibration, per_action, window_s)
    level = resolve_trial_level(maxima, target_trial_fpr, window_s, what, sum(s.out_of_fold for s in scored))
    if level.warning:
        log.warning(level.warning)
    out = calibration.scaled(level.level) if level.trials else calibration
    out.mode, out.trial = "trial", level
    return out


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
