"""The conformance kit for plugin authors: does a plugin keep taskmon's contract?

Modelled on scikit-learn's ``check_estimator``. :func:`check_detector` runs
the detector contract's checks on small simulated trials and raises
:class:`ConformanceError` naming the first check that fails and what was
wrong; it returns the names of the checks that passed. A plugin's own test
is one line::

    from taskmon.testing import check_detector
    from taskmon_force_zscore import ForceZScoreDetector

    def test_force_zscore_keeps_the_contract():
        check_detector(ForceZScoreDetector)

:func:`check_feature` and :func:`check_action_predictor` do the same, smaller,
for shared features and action predictors.

The checks of a detector, in order (:data:`DETECTOR_CHECKS`):

``attributes``
    ``name``/``version`` are non-empty strings, ``modalities`` a tuple of the
    task vocabulary's modalities, ``features`` a tuple of installed feature
    names, ``recommended_nominal_trials`` an int, the flags bools.
``config``
    when the class declares ``config_model`` (a pydantic model): its defaults
    validate, an unknown key is rejected, its JSON schema builds; the class
    builds on the task with its default config.
``fit``
    ``fit`` on simulated trials (nominal ones; failures too when
    ``learns_from_failures``) returns and leaves ``fitted`` True.
``score_frame``
    on every frame of a trial ``score_frame`` returns a ``Score``, a real
    number or None, and every value is finite or NaN (never infinite); so do
    ``action_ended`` (called when the action changes) and ``trial_ended``.
``reset``
    scoring trial A, then B, then A again gives the same scores for A both
    times: ``reset`` forgets per-trial state (checked before the checks
    below, which replay trials one after another).
``calibration``
    ``calibrate`` on nominal trials returns a ``Calibration`` (also in
    ``detector.calibration``). With the default calibration, the normalised
    scores of the calibration trials have their median at 0 and their
    ``1 - target_fpr`` quantile at 1, per action when ``per_action_thresholds``.
    A detector that calibrates its own way must give finite thresholds with
    a positive scale.
``save_load``
    ``save`` writes ``detector.json`` and safetensors files only (no pickle),
    and ``load`` gives bit-identical raw scores and the same calibration.
``missing_modality``
    frames where a modality the detector reads is None (a dropped sensor)
    do not raise.

Trials come from taskmon's simulator (:func:`taskmon.simulator.simulate_trial`)
on a bundled task, at a tiny image size and a low frame rate so the checks
run in seconds. A heavy detector declares fast settings for the kit as class
attributes, like scikit-learn's per-estimator check parameters:

``check_config``
    config overrides used by the kit only (few epochs, tiny networks);
``check_task``
    the bundled task to simulate (default: the simulated task that provides
    most of the detector's modalities).
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, get_args

import numpy as np

from taskmon.detectors.contract import Calibration, Detector, FrameContext, Score, Threshold, replay
from taskmon.detectors.frames import FrameLoop
from taskmon.errors import TaskmonError
from taskmon.features.cache import Feature, FeatureCache, feature_classes
from taskmon.observation import observations_from_trial
from taskmon.simulator.dataset import SCENARIOS, simulate_trial, simulated_failures
from taskmon.task.loading import load_task
from taskmon.task.model import Modality, TaskModel
from taskmon.tracking.predictor import ActionPredictor, trials_with_timeline
from taskmon.tracking.timeline import TimelineTracker
from taskmon.trial.trial import GRIPPER, JOINT_POSITIONS, JOINT_VELOCITIES, TACTILE, WRENCH, Trial

#: The checks :func:`check_detector` runs, in order.
DETECTOR_CHECKS = ("attributes", "config", "fit", "score_frame", "reset", "calibration", "save_load",
                   "missing_modality")
#: The checks :func:`check_feature` runs, in order.
FEATURE_CHECKS = ("attributes", "config", "compute", "missing_modality", "reset")
#: The checks :func:`check_action_predictor` runs, in order.
PREDICTOR_CHECKS = ("attributes", "config", "fit", "predict", "save_load")

#: Every modality a task may name (the task YAML's vocabulary).
KNOWN_MODALITIES: tuple[str, ...] = get_args(Modality)
#: Bundled simulated tasks, in the order the kit tries them.
SIMULATED_TASKS: tuple[str, ...] = tuple(SCENARIOS)
#: Image size (width, height) and frame rate of the kit's simulated trials.
CHECK_SIZE = (48, 36)
CHECK_FPS = 4.0
#: Nominal trials to fit on, and nominal trials to calibrate on.
CHECK_FIT_TRIALS = 3
CHECK_CALIBRATION_TRIALS = 2
SEED = 0

#: Observation fields that carry each modality (what a dropped sensor leaves None).
_OBSERVATION_FIELDS: dict[str, tuple[str, ...]] = {
    "video": ("frame", "rendered_body"),
    "joints": ("joint_positions", "joint_velocities"),
    "wrench": ("wrench",),
    "gripper": ("gripper",),
    "tactile": ("tactile",),
}
_TRIAL_STREAMS: dict[str, tuple[str, ...]] = {
    "joints": (JOINT_POSITIONS, JOINT_VELOCITIES), "wrench": (WRENCH,), "gripper": (GRIPPER,), "tactile": (TACTILE,)}


class ConformanceError(TaskmonError, AssertionError):
    """A plugin breaks the contract: ``check`` names the check, the message says what was wrong."""

    def __init__(self, plugin: str, check: str, message: str) -> None:
        self.plugin = plugin
        self.check = check
        self.detail = message
        super().__init__(f"{plugin} fails check '{check}': {message}")

    def __str__(self) -> str:
        return f"{self.plugin} fails check '{self.check}': {self.detail}"


# -- detectors -------------------------------------------------------------------------------
def check_detector(detector_class: type[Detector], task: TaskModel | str | None = None, *,
                   trials: Sequence[Trial] | None = None, config: Mapping[str, Any] | None = None,
                   target_fpr: float = 0.05) -> list[str]:
    """Run the detector contract's checks (:data:`DETECTOR_CHECKS`); the names of those that passed.

    ``task`` is a task model or a bundled task's name (default: the class's
    ``check_task``, else the simulated task with most of its modalities);
    ``trials`` replaces the simulated ones (nominal ones are fitted on and
    calibrated on, the last one is scored); ``config`` replaces the class's
    ``check_config``. ``target_fpr`` is the rate the calibration check
    calibrates at (0.05 rather than taskmon's 0.01, so that the quantile is
    not simply the maximum of the few calibration frames). Raises
    :class:`ConformanceError` at the first failing check.
    """
    label = f"detector {getattr(detector_class, '__name__', detector_class)!r}"
    passed: list[str] = []

    def fail(check: str, message: str) -> ConformanceError:
        return ConformanceError(label, check, message)

    _check_detector_attributes(detector_class, fail)
    passed.append("attributes")

    task_model = _kit_task(detector_class, task)
    run_config = dict(getattr(detector_class, "check_config", {}) if config is None else config)
    _check_config_model(detector_class, fail)
    try:
        detector = detector_class(task_model, run_config)
    except Exception as exc:  # noqa: BLE001 - the kit reports, it does not crash
        raise fail("config", f"{detector_class.__name__}(task {task_model.task!r}, {run_config!r}) raised "
                             f"{type(exc).__name__}: {exc}") from exc
    passed.append("config")

    fit_trials, calibration_trials, scored = _detector_trials(detector_class, task_model, trials)
    _guard(fail, "fit", lambda: detector.fit(fit_trials))
    if not detector.fitted:
        raise fail("fit", "fit returned but 'fitted' is still False (set self.fitted = True at the end of fit)")
    passed.append("fit")

    first = _guard(fail, "score_frame", lambda: _raw_scores(detector, scored, fail))
    passed.append("score_frame")

    # before the checks that replay trials one after another and assume each replay starts afresh
    other = fit_trials[0]
    _guard(fail, "reset", lambda: _raw_scores(detector, other, fail))
    again = _guard(fail, "reset", lambda: _raw_scores(detector, scored, fail))
    if not _same_scores(first, again):
        raise fail("reset", f"scoring trial {scored.name!r} again after another trial gave other scores "
                            f"({_first_difference(first, again)}): reset() must forget per-trial state")
    passed.append("reset")

    _check_calibration(detector, calibration_trials, target_fpr, fail)
    passed.append("calibration")
    # verdicts at action and trial ends may read the calibration: compare what a calibrated detector gives
    scores = _guard(fail, "calibration", lambda: _raw_scores(detector, scored, fail))

    _check_save_load(detector, task_model, scored, scores, fail)
    passed.append("save_load")

    for modality in [m for m in detector_class.modalities if m in _OBSERVATION_FIELDS]:
        _guard(fail, "missing_modality", lambda m=modality: _raw_scores(detector, scored, fail, m),
               f"with '{modality}' None on some frames: ")
    passed.append("missing_modality")

    return passed


def _check_detector_attributes(cls: type, fail: Callable[[str, str], ConformanceError]) -> None:
    if not (isinstance(cls, type) and issubclass(cls, Detector)):
        raise fail("attributes", f"{cls!r} is not a subclass of taskmon.detectors.contract.Detector")
    for attribute in ("name", "version"):
        value = getattr(cls, attribute, None)
        if not isinstance(value, str) or not value:
            raise fail("attributes", f"'{attribute}' must be a non-empty string, got {value!r}")
    if cls.name == Detector.name:
        raise fail("attributes", f"'name' is still the base class's {Detector.name!r}: set it to the entry-point name")
    if not isinstance(cls.modalities, tuple) or any(m not in KNOWN_MODALITIES for m in cls.modalities):
        raise fail("attributes", f"'modalities' must be a tuple of {', '.join(KNOWN_MODALITIES)}; "
                                 f"got {cls.modalities!r}")
    installed = feature_classes()
    if not isinstance(cls.features, tuple) or any(f not in installed for f in cls.features):
        raise fail("attributes", f"'features' must be a tuple of installed features "
                                 f"({', '.join(sorted(installed)) or 'none'}); got {cls.features!r}")
    trials = cls.recommended_nominal_trials
    if not isinstance(trials, int) or isinstance(trials, bool) or trials < 0:
        raise fail("attributes", f"'recommended_nominal_trials' must be an int >= 0, got {trials!r}")
    for flag in ("learns_from_failures", "kinematic", "per_action_thresholds"):
        if not isinstance(getattr(cls, flag), bool):
            raise fail("attributes", f"'{flag}' must be a bool, got {getattr(cls, flag)!r}")


def _check_config_model(cls: type, fail: Callable[[str, str], ConformanceError]) -> None:
    """The class's ``config_model`` (when it declares one): defaults validate, unknown keys fail, schema builds."""
    model = getattr(cls, "config_model", None)
    if model is None:
        return
    try:
        model()
    except Exception as exc:  # noqa: BLE001
        raise fail("config", f"config_model's defaults do not validate: {type(exc).__name__}: {exc}") from exc
    try:
        model.model_validate({"no_such_key_of_the_kit": 1})
    except Exception:  # noqa: BLE001 - rejected, as it must be
        pass
    else:
        raise fail("config", "config_model accepts an unknown key (declare it with extra='forbid')")
    try:
        model.model_json_schema()
    except Exception as exc:  # noqa: BLE001
        raise fail("config", f"config_model's JSON schema does not build: {type(exc).__name__}: {exc}") from exc


def _check_calibration(detector: Detector, trials: Sequence[Trial], target_fpr: float,
                       fail: Callable[[str, str], ConformanceError]) -> None:
    calibration = _guard(fail, "calibration", lambda: detector.calibrate(trials, target_fpr))
    if not isinstance(calibration, Calibration):
        raise fail("calibration", f"calibrate returned {type(calibration).__name__}, not a Calibration")
    if detector.calibration is not calibration:
        raise fail("calibration", "calibrate must also set detector.calibration to the Calibration it returns")
    for where, threshold in [("default", calibration.default), *calibration.per_action.items()]:
        if not (math.isfinite(threshold.threshold) and math.isfinite(threshold.scale) and threshold.scale > 0):
            raise fail("calibration", f"threshold {where}: {threshold} (threshold and scale must be finite, "
                                      f"scale > 0)")
    if type(detector).calibrate is not Detector.calibrate:
        return  # its own calibration: only the thresholds' sanity is the contract
    values: list[float] = []
    by_action: dict[int, list[float]] = {}
    for trial in trials:
        for action_id, raw in replay(detector, trial):
            value = _value(raw)
            if value is not None and math.isfinite(value):
                values.append(value)
                if action_id is not None:
                    by_action.setdefault(action_id, []).append(value)
    groups: list[tuple[str, Threshold, list[float]]] = [("all actions", calibration.default, values)]
    if detector.per_action_thresholds:
        groups += [(f"action {a}", calibration.per_action[a], v) for a, v in sorted(by_action.items())
                   if a in calibration.per_action]
    for where, threshold, group in groups:
        if len(group) < 2 or np.ptp(group) == 0:
            continue  # a constant nominal score has no spread to map
        normalised = np.array([threshold.normalise(v) for v in group])
        median = float(np.median(normalised))
        quantile = float(np.quantile(normalised, 1.0 - target_fpr, method="higher"))
        if abs(median) > 1e-6 or abs(quantile - 1.0) > 1e-6:
            raise fail("calibration", f"{where}: the normalised nominal scores have median {median:.4g} "
                                      f"(expected 0) and {1 - target_fpr:g} quantile {quantile:.4g} (expected 1)")


def _check_save_load(detector: Detector, task: TaskModel, trial: Trial, scores: list[float | None],
                     fail: Callable[[str, str], ConformanceError]) -> None:
    cls = type(detector)
    with tempfile.TemporaryDirectory(prefix="taskmon-check-") as tmp:
        folder = Path(tmp) / detector.instance_name
        _guard(fail, "save_load", lambda: detector.save(folder))
        _only_json_and_safetensors(folder, "detector.json", fail)
        loaded = _guard(fail, "save_load", lambda: cls.load(folder, task))
    if not isinstance(loaded, cls):
        raise fail("save_load", f"load returned {type(loaded).__name__}, not {cls.__name__}")
    before = detector.calibration.to_json() if detector.calibration else None
    after = loaded.calibration.to_json() if loaded.calibration else None
    if before != after:
        raise fail("save_load", f"the calibration changed through save/load: {before} -> {after}")
    again = _guard(fail, "save_load", lambda: _raw_scores(loaded, trial, fail))
    if not _same_scores(scores, again):
        raise fail("save_load", f"the loaded detector scores trial {trial.name!r} differently "
                                f"({_first_difference(scores, again)}): state_tensors/extra_state lose state")


def _only_json_and_safetensors(folder: Path, config_file: str, fail: Callable[[str, str], ConformanceError]) -> None:
    files = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())
    if config_file not in files:
        raise fail("save_load", f"save did not write {config_file} (wrote: {', '.join(files) or 'nothing'})")
    other = [f for f in files if f != config_file and not f.endswith(".safetensors")]
    if other:
        raise fail("save_load", f"save wrote {', '.join(other)}: only {config_file} and .safetensors files "
                                f"are allowed (never pickle)")


def _raw_scores(detector: Detector, trial: Trial, fail: Callable[[str, str], ConformanceError],
                dropped: str | None = None) -> list[float | None]:
    """Every raw value a trial gets: per frame, then at each action's end and at the trial's end.

    ``action_ended`` is called when the action changes (and after the last
    frame) and ``trial_ended`` after the last frame, as the monitor does; each
    return is checked to be a Score, a real number or None. ``dropped``: a
    modality that is None on alternate stretches of 3 frames (a dropped sensor).
    """
    fields = _OBSERVATION_FIELDS.get(dropped or "", ())
    check = "missing_modality" if dropped else "score_frame"
    score_frame = detector.score_frame
    ends: list[tuple[str, Score | float | None]] = []
    last: list[FrameContext] = []

    def scored(context: FrameContext) -> Score | float | None:
        if fields and (context.index // 3) % 2 == 1:
            context = dataclasses.replace(
                context, observation=dataclasses.replace(context.observation, **dict.fromkeys(fields)))
        if last and last[0].action.id is not None and last[0].action.id != context.action.id:
            ends.append((f"action_ended({last[0].action.name})", detector.action_ended(last[0].action, last[0])))
        last[:] = [context]
        return score_frame(context)

    detector.score_frame = scored  # type: ignore[method-assign]
    try:
        frames = [("score_frame", raw) for _, raw in replay(detector, trial)]
    finally:
        del detector.score_frame
    if last and last[0].action.id is not None:
        ends.append((f"action_ended({last[0].action.name})", detector.action_ended(last[0].action, last[0])))
    ends.append(("trial_ended", detector.trial_ended(last[0] if last else None)))
    if len(frames) != trial.n_frames:
        raise fail(check, f"{len(frames)} scores for the {trial.n_frames} frames of {trial.name!r}")
    out: list[float | None] = []
    for index, (call, raw) in enumerate(frames + ends):
        where = f"frame {index} of {trial.name!r}" if call == "score_frame" else f"{call} of {trial.name!r}"
        if raw is not None and not isinstance(raw, Score) and not _is_real(raw):
            raise fail(check, f"{where}: {call.split('(')[0]} returned {type(raw).__name__} {raw!r}; "
                                      f"expected a Score, a float or None")
        if isinstance(raw, Score):
            if not _is_real(raw.value):
                raise fail(check, f"{where}: Score.value is {type(raw.value).__name__} {raw.value!r}, "
                                          f"not a float")
            if raw.evidence is not None and not isinstance(raw.evidence, str):
                raise fail(check, f"{where}: Score.evidence is {type(raw.evidence).__name__}, "
                                          f"not a string or None")
        value = _value(raw)
        if value is not None and math.isinf(value):
            raise fail(check, f"{where}: score {value} is infinite (use NaN for no opinion)")
        out.append(value)
    return out


# -- features ---------------------------------------------------------------------------------
def check_feature(feature_class: type[Feature], task: TaskModel | str | None = None, *,
                  trials: Sequence[Trial] | None = None, config: Mapping[str, Any] | None = None) -> list[str]:
    """Run the feature contract's checks (:data:`FEATURE_CHECKS`); the names of those that passed.

    ``compute`` runs through a :class:`FeatureCache` (with the installed
    features it ``requires``) on every frame of a simulated trial; ``reset``
    checks that the values after ``reset`` repeat exactly; ``missing_modality``
    drops the video frame and the joints on alternate stretches of frames.
    """
    label = f"feature {getattr(feature_class, '__name__', feature_class)!r}"

    def fail(check: str, message: str) -> ConformanceError:
        return ConformanceError(label, check, message)

    if not (isinstance(feature_class, type) and issubclass(feature_class, Feature)):
        raise fail("attributes", f"{feature_class!r} is not a subclass of taskmon.features.cache.Feature")
    name = getattr(feature_class, "name", None)
    if not isinstance(name, str) or not name:
        raise fail("attributes", f"'name' must be a non-empty string, got {name!r}")
    classes = {**feature_classes(), name: feature_class}
    if not isinstance(feature_class.requires, tuple) or any(r not in classes for r in feature_class.requires):
        raise fail("attributes", f"'requires' must be a tuple of installed features, got {feature_class.requires!r}")
    if not isinstance(feature_class.stateful, bool):
        raise fail("attributes", f"'stateful' must be a bool, got {feature_class.stateful!r}")
    passed = ["attributes"]

    task_model = _named_task(task) if task is not None else load_task(SIMULATED_TASKS[0])
    if config is not None:
        task_model = task_model.model_copy(update={"features": {**task_model.features, name: dict(config)}})
    _check_config_model(feature_class, fail)
    _guard(fail, "config", lambda: FeatureCache(task_model, (name,), classes=classes))
    passed.append("config")

    if trials:
        nominal = _nominal(trials)
        trial, other = nominal[0], nominal[-1]
    else:
        trial, other = (_simulate(task_model, SEED + i, None, video=True) for i in range(2))
    cache = _guard(fail, "compute", lambda: FeatureCache(task_model, (name,), classes=classes))
    values = _guard(fail, "compute", lambda: _feature_values(cache, name, trial, None))
    passed.append("compute")
    for modality in ("video", "joints"):
        _guard(fail, "missing_modality", lambda m=modality: _feature_values(cache, name, trial, m),
               f"with '{modality}' None on some frames: ")
    passed.append("missing_modality")
    _guard(fail, "reset", lambda: _feature_values(cache, name, other, None))
    again = _guard(fail, "reset", lambda: _feature_values(cache, name, trial, None))
    for index, (a, b) in enumerate(zip(values, again)):
        if not _same_value(a, b):
            raise fail("reset", f"frame {index} of {trial.name!r}: the value differs when the trial is computed "
                                f"again after another one ({_short(a)} then {_short(b)}): reset() must forget history")
    passed.append("reset")
    return passed


def _feature_values(cache: FeatureCache, name: str, trial: Trial, dropped: str | None) -> list[Any]:
    """The feature's value on every frame of a trial, from a reset cache (``dropped``: a modality left None)."""
    loop = FrameLoop(cache.task, cache, TimelineTracker(cache.task))  # the one frame loop, fed altered observations
    loop.reset()
    values = []
    fields = _OBSERVATION_FIELDS.get(dropped or "", ())
    for observation in observations_from_trial(trial, with_frames=True):
        if fields and (observation.index // 3) % 2 == 1:
            observation = dataclasses.replace(observation, **dict.fromkeys(fields))
        values.append(loop.step(observation).features.get(name))
        loop.end_frame()
    return values


# -- action predictors -----------------------------------------------------------------------
def check_action_predictor(predictor_class: type[ActionPredictor], task: TaskModel | str | None = None, *,
                           trials: Sequence[Trial] | None = None,
                           config: Mapping[str, Any] | None = None) -> list[str]:
    """Run the action predictor contract's checks (:data:`PREDICTOR_CHECKS`); the names of those that passed.

    ``predict`` must give one action id of the task and one confidence in
    [0, 1] per frame; ``save``/``load`` must give identical predictions from
    ``predictor.json`` and safetensors files only. ``config`` replaces the
    class's ``check_config``.
    """
    label = f"action predictor {getattr(predictor_class, '__name__', predictor_class)!r}"

    def fail(check: str, message: str) -> ConformanceError:
        return ConformanceError(label, check, message)

    if not (isinstance(predictor_class, type) and issubclass(predictor_class, ActionPredictor)):
        raise fail("attributes", f"{predictor_class!r} is not a subclass of taskmon.tracking.predictor.ActionPredictor")
    for attribute in ("name", "version"):
        value = getattr(predictor_class, attribute, None)
        if not isinstance(value, str) or not value:
            raise fail("attributes", f"'{attribute}' must be a non-empty string, got {value!r}")
    passed = ["attributes"]

    task_model = _named_task(task) if task is not None else load_task(getattr(predictor_class, "check_task",
                                                                              SIMULATED_TASKS[0]))
    run_config = dict(getattr(predictor_class, "check_config", {}) if config is None else config)
    _check_config_model(predictor_class, fail)
    predictor = _guard(fail, "config", lambda: predictor_class(task_model, run_config))
    passed.append("config")

    if trials is None:
        kinds = [None, *simulated_failures(task_model)]
        trials = [_simulate(task_model, SEED + i, kinds[i % len(kinds)], video=False)
                  for i in range(CHECK_FIT_TRIALS + 1)]
    labelled = trials_with_timeline(trials)
    if len(labelled) < 2:
        raise fail("fit", "the check needs at least two trials with a recorded action timeline")
    fit_trials, scored = labelled[:-1], labelled[-1]
    _guard(fail, "fit", lambda: predictor.fit(fit_trials))
    passed.append("fit")

    def predicted(p: ActionPredictor) -> tuple[np.ndarray, np.ndarray]:
        actions, confidence = p.predict(scored)
        return np.asarray(actions), np.asarray(confidence)

    actions, confidence = _guard(fail, "predict", lambda: predicted(predictor))
    n = scored.n_frames
    if actions.shape != (n,) or confidence.shape != (n,):
        raise fail("predict", f"predict returned shapes {actions.shape} and {confidence.shape} for a trial of "
                              f"{n} frames; expected ({n},) and ({n},)")
    if not np.issubdtype(actions.dtype, np.integer):
        raise fail("predict", f"action ids have dtype {actions.dtype}, not an integer type")
    unknown = sorted(set(np.unique(actions).tolist()) - {a.id for a in task_model.actions})
    if unknown:
        raise fail("predict", f"action ids {unknown} are not actions of task {task_model.task!r}")
    if not (np.all(np.isfinite(confidence)) and np.all((confidence >= 0) & (confidence <= 1))):
        raise fail("predict", f"confidences must be in [0, 1], got [{np.nanmin(confidence)}, {np.nanmax(confidence)}]")
    passed.append("predict")

    with tempfile.TemporaryDirectory(prefix="taskmon-check-") as tmp:
        folder = Path(tmp) / "predictor"
        _guard(fail, "save_load", lambda: predictor.save(folder))
        _only_json_and_safetensors(folder, "predictor.json", fail)
        loaded = _guard(fail, "save_load", lambda: predictor_class.load(folder, task_model))
    actions2, confidence2 = _guard(fail, "save_load", lambda: predicted(loaded))
    if not (np.array_equal(actions, actions2) and np.array_equal(confidence, confidence2)):
        raise fail("save_load", "the loaded predictor predicts differently: state_tensors/extra_state lose state")
    passed.append("save_load")
    return passed


# -- trials and tasks -------------------------------------------------------------------------
def _named_task(task: TaskModel | str) -> TaskModel:
    return task if isinstance(task, TaskModel) else load_task(task)


def _kit_task(cls: type[Detector], task: TaskModel | str | None) -> TaskModel:
    """The given task, the class's ``check_task``, or the simulated task with most of its modalities."""
    if task is not None:
        return _named_task(task)
    named = getattr(cls, "check_task", None)
    if named:
        return load_task(named)
    tasks = [load_task(name) for name in SIMULATED_TASKS]
    return max(tasks, key=lambda t: len(set(cls.modalities) & set(t.modalities)))


def _simulate(task: TaskModel, seed: int, failure: str | None, video: bool) -> Trial:
    name = f"check_{failure or 'nominal'}_{seed}"
    return simulate_trial(task, seed, failure, size=CHECK_SIZE, fps=CHECK_FPS, name=name, video=video)


def _nominal(trials: Sequence[Trial]) -> list[Trial]:
    return [t for t in trials if t.labels.is_nominal is not False]


def _detector_trials(cls: type[Detector], task: TaskModel,
                     trials: Sequence[Trial] | None) -> tuple[list[Trial], list[Trial], Trial]:
    """(fit trials, nominal calibration trials, the trial that is scored)."""
    if trials is not None:
        nominal = _nominal(trials)
        if len(nominal) < 2:
            raise TaskmonError(f"check_detector needs at least two nominal trials, got {len(nominal)}")
        half = max(1, len(nominal) // 2)
        fit = list(trials) if cls.learns_from_failures else nominal[:half]
        return fit, nominal[half:], nominal[-1]
    video = "video" in cls.modalities or bool(cls.features)
    fit = [_simulate(task, SEED + i, None, video) for i in range(CHECK_FIT_TRIALS)]
    if cls.learns_from_failures:
        fit += [_simulate(task, SEED + 100 + i, failure, video) for i, failure in enumerate(simulated_failures(task))]
    calibration = [_simulate(task, SEED + 200 + i, None, video) for i in range(CHECK_CALIBRATION_TRIALS)]
    return fit, calibration, calibration[-1]


# -- small helpers -----------------------------------------------------------------------------
def _guard(fail: Callable[[str, str], ConformanceError], check: str, call: Callable[[], Any], prefix: str = "") -> Any:
    """Run ``call``; an exception becomes the named check's failure (a ConformanceError passes through)."""
    try:
        return call()
    except ConformanceError:
        raise
    except Exception as exc:  # noqa: BLE001 - the kit reports which check raised what
        raise fail(check, f"{prefix}raised {type(exc).__name__}: {exc}") from exc


def _is_real(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def _value(raw: Score | float | None) -> float | None:
    if raw is None:
        return None
    return float(raw.value if isinstance(raw, Score) else raw)


def _same_scores(a: Sequence[float | None], b: Sequence[float | None]) -> bool:
    """Bit-identical: the same frames have no opinion, the others the same float (NaN equals NaN)."""
    if len(a) != len(b):
        return False
    return all((x is None and y is None) or (x is not None and y is not None and (x == y or (x != x and y != y)))
               for x, y in zip(a, b))


def _first_difference(a: Sequence[float | None], b: Sequence[float | None]) -> str:
    if len(a) != len(b):
        return f"{len(a)} then {len(b)} frames"
    for index, (x, y) in enumerate(zip(a, b)):
        if not _same_scores([x], [y]):
            return f"frame {index}: {x!r} then {y!r}"
    return "no difference"


def _same_value(a: Any, b: Any) -> bool:
    """Exact equality of feature values: arrays, dataclasses, mappings, sequences, numbers."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.shape == b.shape
                and np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"))
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and all(_same_value(getattr(a, f.name), getattr(b, f.name))
                                          for f in dataclasses.fields(a))
    if isinstance(a, Mapping):
        return isinstance(b, Mapping) and a.keys() == b.keys() and all(_same_value(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return (isinstance(b, (list, tuple)) and len(a) == len(b)
                and all(_same_value(x, y) for x, y in zip(a, b)))
    if isinstance(a, float) and isinstance(b, float) and a != a and b != b:
        return True
    return bool(a == b)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."
