"""Fit: train and calibrate a task's detectors on a folder of trials and write a models folder.

Which trials each detector sees follows the dataset's ``split.json`` when
there is one (the simulator writes it): detectors that learn from nominal
executions get the nominal ``train`` trials, detectors that learn from
labelled failures get every ``train`` and ``val`` trial, and thresholds are
calibrated on the nominal ``val`` trials (the nominal training trials when
there is no ``val``). Without ``split.json`` all trials are used and their
labels decide. The fitted models land in a models folder
(:mod:`taskmon.pipeline.models`) that monitoring and evaluation read.

The expected action durations are computed once, from the nominal training
trials, before any detector is fitted; every detector gets them
(``Detector.expected_durations``) and models.json stores them
(``expected_durations_s``)::

    from taskmon.pipeline.fit import fit_task
    from taskmon.task import load_task

    result = fit_task(load_task("bookshelf_place"), "data", "models")
    print(result.models_path, result.expected_durations)
"""

from __future__ import annotations

import inspect
import logging
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from taskmon.atomic import atomic_folder, output_lock
from taskmon.detectors import discovery
from taskmon.detectors.contract import DEFAULT_TARGET_FPR, Detector
from taskmon.detectors.discovery import build_detectors
from taskmon.detectors.fitted import fit_detector
from taskmon.detectors.frames import needs_frames, replay_key, replay_trial
from taskmon.detectors.score import Score
from taskmon.errors import ModelFileError, PluginError, Problem, TaskModelError, TaskmonError, TrialError
from taskmon.features.cache import FeatureCache
from taskmon.features.disk import DiskCache, open_cache
from taskmon.features.store import FeatureStore, shared_features
from taskmon.pipeline.engine import SERIAL, Engine, run_trials, trial_size
from taskmon.pipeline.identify import learn_identification, write_identification
from taskmon.pipeline.models import MODELS_FILE, prepare_models_dir, write_models
from taskmon.pipeline.problems import TrialProblem, load_each
from taskmon.task.loading import field_problem
from taskmon.task.model import DetectorSpec, TaskModel
from taskmon.tracking.durations import expected_durations
from taskmon.trial.layouts import find_trials, read_split
from taskmon.trial.trial import Trial

log = logging.getLogger(__name__)


@dataclass
class FitData:
    """The trials each role gets, chosen by split.json or by labels."""

    nominal_train: list[Trial]
    labelled_train: list[Trial]  # train + val, nominal and failures, for detectors that learn from failures
    calibration: list[Trial]
    notes: list[str] = field(default_factory=list)
    skipped: list[TrialProblem] = field(default_factory=list)  # trials that failed to load, left out
    val_names: frozenset[str] = frozenset()  # the trials of the val split (held out for confidence calibration)


@dataclass(frozen=True)
class NominalViolation:
    """A YAML expectation that a nominal training trial breaks: its bound contradicts the data."""

    trial: str
    action: str
    expectation: str
    trial_time: float  # seconds since the trial started
    sentence: str  # the detector's words ("expectation 'x': fz 1.20 N, expected above 1.80 N at t=...")
    bound: float | None = None  # the bound it broke

    def message(self) -> str:
        if self.sentence:  # names the expectation, the value, the bound, the time and the action
            return f"nominal training trial {self.trial} breaks a bound: {self.sentence}"
        return (f"nominal training trial {self.trial} violates expectation {self.expectation!r} in action "
                f"{self.action!r} at t={self.trial_time:.2f} s")


@dataclass
class FitResult:
    """What :func:`fit_task` wrote and learned."""

    models_path: Path  # MODELS_DIR/models.json
    detectors: list[Detector]
    statistics: dict[str, Any]  # the "fit" field of models.json
    expected_durations: dict[int, float]  # seconds per action id, models.json's "expected_durations_s"
    data: FitData
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    violations: list[NominalViolation] = field(default_factory=list)  # bounds broken by nominal training trials

    @property
    def folder(self) -> Path:
        """The models folder."""
        return self.models_path.parent


def is_nominal(trial: Trial) -> bool:
    """Unlabelled trials count as nominal (recordings of normal operation)."""
    return trial.labels.is_nominal is not False


def select_trials(folder: str | Path, fail_fast: bool = False) -> FitData:
    """Load the trials of ``folder`` and give each its role (see the module docstring).

    A trial that fails to load is reported and left out (``FitData.skipped``);
    ``fail_fast`` raises instead.
    """
    folder = Path(folder)
    splits = read_split(folder)
    notes: list[str] = []
    skipped: list[TrialProblem] = []
    if splits is not None:
        train = load_each(find_trials(folder, "train"), skipped, fail_fast)
        val = load_each(find_trials(folder, "val"), skipped, fail_fast) if splits.get("val") else []
    else:
        train, val = load_each(find_trials(folder), skipped, fail_fast), []
        notes.append("no split.json: every trial is used, labels decide what is nominal")
    unlabelled = [t.name for t in train + val if t.labels.is_nominal is None]
    if unlabelled:
        notes.append(f"{len(unlabelled)} trials have no labels and are taken as nominal")
    nominal_train = [t for t in train if is_nominal(t)]
    nominal_val = [t for t in val if is_nominal(t)]
    if not nominal_train:
        raise TrialError(f"{folder}: no nominal training trial to fit on"
                         + (" (split 'train' of split.json)" if splits is not None else ""))
    calibration = nominal_val or nominal_train
    if not nominal_val:
        notes.append("thresholds calibrated on the nominal training trials (no nominal val trials)")
    return FitData(nominal_train, train + val, calibration, notes, skipped, frozenset(t.name for t in val))


class _ProgressBar:
    """Adapts the detector's ``progress(done, total)`` callback to a tqdm bar on stderr."""

    def __init__(self, label: str, shown: bool) -> None:
        from tqdm import tqdm

        self.bar = tqdm(desc=label, unit="step", disable=not shown, file=sys.stderr, leave=True)

    def __call__(self, done: int, total: int) -> None:
        if self.bar.total != total:
            self.bar.total = total
        self.bar.n = done
        self.bar.refresh()

    def close(self) -> None:
        self.bar.close()


def trial_targets(task: TaskModel, detectors: Sequence[Detector],
                  target_trial_fpr: float | None = None) -> tuple[float | None, dict[str, float | None]]:
    """The fused trial-level target and each detector's (``--target-trial-fpr`` over the YAML's).

    A detector's ``target_trial_fpr`` in the YAML wins over ``fusion.target_trial_fpr``
    for its own calibration; ``--target-trial-fpr`` sets both for every detector.
    None: frame mode.
    """
    fused = target_trial_fpr if target_trial_fpr is not None else task.fusion.target_trial_fpr
    specs = {spec.instance_name: spec for spec in task.detectors}
    per: dict[str, float | None] = {}
    for detector in detectors:
        spec = specs.get(detector.instance_name)
        own = spec.target_trial_fpr if spec is not None else None
        per[detector.instance_name] = target_trial_fpr if target_trial_fpr is not None else \
            (own if own is not None else fused)
    return fused, per


def fit_detectors(task: TaskModel, detectors: Sequence[Detector], data: FitData, target_fpr: float,
                  progress: bool = True, warnings: list[str] | None = None,
                  target_trial_fpr: float | None = None, *, engine: Engine = SERIAL,
                  cache: DiskCache | None = None) -> dict[str, Any]:
    """Fit and calibrate each detector; returns per-detector statistics for models.json.

    Warnings (too few nominal trials for a detector, a trial-level target
    the calibration trials cannot resolve) are logged and, when
    ``warnings`` is a list, appended to it. ``target_trial_fpr`` overrides
    the YAML's trial-level targets (:func:`trial_targets`). With a disk
    ``cache`` the shared features are kept between runs; with a parallel
    ``engine`` as well, the features of every trial are first computed on the
    engine's workers (:func:`extract_features`) and the detectors then read them.
    """
    stats: dict[str, Any] = {}
    _, targets = trial_targets(task, detectors, target_trial_fpr)
    if cache is not None and (engine.kind == "ray" or engine.local_workers > 1):
        extract_features(task, detectors, data, cache, engine=engine, progress=progress)
    # one store for the whole run: a shared feature (flow, body, registration) is computed once per trial
    with shared_features(FeatureStore(disk=cache)):
        for detector in detectors:
            stats[detector.instance_name] = _fit_one(detector, data, target_fpr, progress, warnings,
                                                     targets.get(detector.instance_name))
    return stats


def calibrate_accepts_trial_target(detector: Detector) -> bool:
    """The detector's ``calibrate`` is the base class's trial-capable one (or accepts its keywords)."""
    try:
        return "target_trial_fpr" in inspect.signature(detector.calibrate).parameters
    except (TypeError, ValueError):
        return False


def calibrate_detector(detector: Detector, data: FitData, target_fpr: float, target_trial_fpr: float | None,
               warnings: list[str] | None) -> dict[str, Any]:
    """Calibrate one detector (trial mode where asked and possible); what models.json records of it."""
    detector.calibration_scores = []
    if calibrate_accepts_trial_target(detector):
        training = [] if detector.learns_from_failures else data.nominal_train
        detector.calibrate(data.calibration, target_fpr=target_fpr, target_trial_fpr=target_trial_fpr,
                           training_trials=training, window_s=detector.task.fusion.min_duration())
    else:
        detector.calibrate(data.calibration, target_fpr=target_fpr)
        if target_trial_fpr is not None:
            message = (f"{detector.instance_name}: its {detector.name} plugin sets its own thresholds (fixed rules "
                       f"or its own trial-level method); the trial-level target {target_trial_fpr:g} does not move "
                       f"them, though its alarms count against the fused target")
            log.info(message)
    calibration = detector.calibration
    own = not detector.calibration_scores  # the plugin set its thresholds itself (rules, its own method)
    info: dict[str, Any] = {"mode": "own" if own else calibration.mode if calibration else "none"}
    if calibration is not None:
        info["threshold"] = round(calibration.default.threshold, 6)
        if calibration.trial is not None:
            info.update({k: v for k, v in calibration.trial.to_json().items() if v is not None})
            if calibration.trial.warning and warnings is not None:
                warnings.append(calibration.trial.warning)
    return info


@dataclass(frozen=True)
class _FeatureJob:
    task: TaskModel
    features: tuple[str, ...]
    durations: dict[int, float]
    cache: DiskCache


def extract_features(task: TaskModel, detectors: Sequence[Detector], data: FitData, cache: DiskCache, *,
                     engine: Engine = SERIAL, progress: bool = False) -> int:
    """Compute the shared features the detectors read for every trial of ``data`` into the disk ``cache``,
    one trial per worker of ``engine``; how many trials were done.

    This is the per-trial part of fitting and calibrating (replaying every
    trial's frames through flow, body projection, registration); the
    detectors' own passes then read the values from the cache, so the fit is
    the same as a serial one. A trial that fails here is left to the fit,
    which reports it as it would have.
    """
    names = tuple(dict.fromkeys(n for d in detectors for n in getattr(d, "features", ())))
    if not names:
        return 0
    seen: dict[str, Path] = {}
    for trial in [*data.nominal_train, *data.labelled_train, *data.calibration]:
        if trial.path is not None:
            seen.setdefault(str(trial.path), Path(trial.path))
    durations = dict(next((d.expected_durations for d in detectors if d.expected_durations), {}))
    job = _FeatureJob(task, names, durations, cache)
    done = 0
    for outcome in run_trials(_features_of, job, list(seen.values()), engine=engine, progress=progress,
                              desc="features", cost_of=trial_size):
        done += outcome.problem is None and outcome.result is None
        if outcome.result is not None:
            log.debug("%s: features not extracted ahead: %s", outcome.item, outcome.result)
    return done


def _features_of(job: _FeatureJob, path: Path) -> str | None:
    """One trial's shared features into the disk cache (in a worker); None, or why it failed."""
    from taskmon.detectors.frames import replay_trial
    from taskmon.trial.layouts import load_trial

    try:
        trial = load_trial(path)
        with shared_features(FeatureStore(budget_mb=0, disk=job.cache)):
            if FeatureCache(job.task, job.features).on_disk(replay_key(trial)):
                return None  # an earlier run stored them all: nothing to compute, nothing to read here
            for context in replay_trial(job.task, trial, features=job.features, expected_durations=job.durations):
                for name in job.features:
                    context.features.get(name)
    except Exception as exc:  # noqa: BLE001 - the fit itself reports a trial that fails
        return f"{type(exc).__name__}: {exc}"
    return None


def _fit_one(detector: Detector, data: FitData, target_fpr: float, progress: bool,
             warnings: list[str] | None, target_trial_fpr: float | None = None) -> dict[str, Any]:
    """Fit and calibrate one detector; its statistics for models.json."""
    trials = data.labelled_train if detector.learns_from_failures else data.nominal_train
    if not detector.learns_from_failures and len(trials) < detector.recommended_nominal_trials:
        message = (f"{detector.instance_name} learns from {len(trials)} nominal trials; "
                   f"{detector.recommended_nominal_trials} or more are recommended, fewer make it flag "
                   f"ordinary variation")
        log.warning(message)
        if warnings is not None:
            warnings.append(message)
    log.debug("fitting %s (%s) on %d trials", detector.instance_name, detector.name, len(trials))
    bar = _ProgressBar(f"fit {detector.instance_name}", progress)
    try:
        start = time.perf_counter()
        cached = fit_detector(detector, trials, progress=bar)
        fit_s = time.perf_counter() - start
        bar.bar.set_description(f"calibrate {detector.instance_name}")
        start = time.perf_counter()
        calibration = calibrate_detector(detector, data, target_fpr, target_trial_fpr, warnings)
        calibrate_s = time.perf_counter() - start
    except TaskmonError:
        raise
    except Exception as exc:  # noqa: BLE001 - name the plugin instead of a deep traceback
        raise PluginError(f"detector {detector.instance_name!r} ({detector.name}) failed while fitting: "
                          f"{type(exc).__name__}: {exc}") from exc
    finally:
        bar.close()
    detector.fitted = True
    log.debug("%s: fit %.3f s, calibrate %.3f s on %d trials", detector.instance_name, fit_s, calibrate_s,
              len(data.calibration))
    return {"type": detector.name, "version": detector.version, "trials": len(trials),
            "calibration_trials": len(data.calibration), "fit_s": round(fit_s, 3),
            **({"fit_from_cache": True} if cached else {}),
            "calibrate_s": round(calibrate_s, 3), "calibration": calibration,
            **({"summary": summary} if (summary := detector.fit_summary()) else {})}


def fuse_calibration(task: TaskModel, detectors: Sequence[Detector], data: FitData,
                     target_trial_fpr: float | None, stats: dict[str, Any],
                     warnings: list[str] | None = None) -> dict[str, Any]:
    """After each detector calibrated itself: the fused alarm's trial-level target and a learned persistence.

    With a fused trial-level target and more than one detector, their
    thresholds are scaled together (:func:`taskmon.pipeline.calibration.calibrate_fusion`);
    with ``fusion.min_duration_s: learn`` the window is learned from the
    nominal alarm durations (:func:`~taskmon.pipeline.calibration.learn_min_duration`).
    Returns models.json's ``fit.fusion`` (empty when neither applies).
    """
    from taskmon.pipeline.calibration import calibrate_fusion, learn_min_duration

    fused_target, _ = trial_targets(task, detectors, target_trial_fpr)
    seen: set[int] = set()
    nominal = [t for t in [*data.nominal_train, *data.calibration] if not (id(t) in seen or seen.add(id(t)))]
    summary: dict[str, Any] = {}
    with shared_features():
        if fused_target is not None and len(detectors) > 1:
            summary.update(calibrate_fusion(task, detectors, nominal, fused_target, task.fusion.min_duration()))
        if task.fusion.learn_min_duration:
            summary["min_duration_s"] = learn_min_duration(task, detectors, nominal, fused_target)
    for detector in detectors:
        info = stats.get(detector.instance_name, {}).get("calibration")
        if info is not None and detector.calibration is not None:
            info["threshold"] = round(detector.calibration.default.threshold, 6)
            if detector.calibration.fused_level != 1.0:
                info["fused_level"] = detector.calibration.fused_level
    if summary.get("warning") and warnings is not None:
        warnings.append(summary["warning"])
    return summary


def fit_statistics(trials_dir: str | Path, data: FitData, target_fpr: float, stats: Mapping[str, Any],
                   total_s: float, target_trial_fpr: float | None = None,
                   fusion: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The ``fit`` field of models.json (built here only)."""
    return {
        "trials_dir": str(trials_dir),
        "nominal_train_trials": len(data.nominal_train),
        "labelled_train_trials": len(data.labelled_train),
        "calibration_trials": len(data.calibration),
        "target_fpr": target_fpr,
        "target_trial_fpr": target_trial_fpr,
        "fusion": dict(fusion or {}),
        "seconds": {name: s["fit_s"] for name, s in stats.items()},
        "detectors": dict(stats),
        "total_s": round(total_s, 3),
    }


def nominal_violations(task: TaskModel, detectors: Sequence[Detector], trials: Sequence[Trial]
                       ) -> list[NominalViolation]:
    """Every YAML expectation a nominal trial violates, first occurrence per (trial, expectation).

    The fitted detectors that can report a YAML expectation by name (their
    :meth:`~taskmon.detectors.contract.Detector.signature_names`) replay each
    trial as the monitor would (per frame, at each action's end, at the
    trial's end); each violation item (``Score.details.items``) that names a
    YAML expectation is a bound the nominal data contradicts.
    """
    yaml_names = task.expectation_names()
    checkers = [d for d in detectors if yaml_names & set(d.signature_names())]
    found: dict[tuple[str, str], NominalViolation] = {}

    def collect(trial: Trial, raw: Score | float | None) -> None:
        if not isinstance(raw, Score):
            return
        for item in raw.details.items:
            name = item.get("expectation")
            if name in yaml_names and (trial.name, name) not in found:
                found[(trial.name, name)] = NominalViolation(
                    trial=trial.name, action=str(item.get("action", "?")), expectation=name,
                    trial_time=float(item.get("trial_time", float("nan"))),
                    sentence=str(item.get("sentence", "")), bound=item.get("bound"))

    for detector in checkers:
        for trial in trials:
            last = None
            for context in replay_trial(task, trial, features=detector.features,
                                        expected_durations=detector.expected_durations,
                                        with_frames=needs_frames([detector]), on_start=detector.reset):
                if last is not None and last.action.id is not None and last.action.id != context.action.id:
                    collect(trial, detector.action_ended(last.action, last))
                collect(trial, detector.score_frame(context))
                last = context
            if last is not None and last.action.id is not None:
                collect(trial, detector.action_ended(last.action, last))
            collect(trial, detector.trial_ended(last))
            detector.reset()
    index = {t.name: k for k, t in enumerate(trials)}
    return sorted(found.values(), key=lambda v: (index.get(v.trial, 0), v.trial_time))


def violation_problems(task: TaskModel, violations: Sequence[NominalViolation]) -> list[Problem]:
    """Each violation as a problem at the broken bound's line in the task YAML (for ``fit --strict``)."""
    where = {e.name: (("actions", i, "expectations", j), e)
             for i, a in enumerate(task.actions) for j, e in enumerate(a.expectations)}
    problems = []
    for v in violations:
        path, expectation = where.get(v.expectation, (("actions",), None))
        if expectation is not None and v.bound is not None and hasattr(expectation, "above"):
            key = "above" if expectation.above is not None and v.bound == expectation.above else "below"
            path = (*path, key) if getattr(expectation, key, None) is not None else path
        problems.append(field_problem(task, path, v.message()))
    return problems


def with_installed_detectors(task: TaskModel, names: Sequence[str]) -> TaskModel:
    """The task, with each of ``names`` that it does not configure added as an installed plugin's defaults.

    ``--detectors motion_expectation`` on a task whose YAML does not list it
    should fit it rather than make the user copy the YAML first; a name that
    is neither configured nor installed is an error naming both lists.
    """
    configured = [s.instance_name for s in task.detectors]
    added = [n for n in names if n not in configured]
    if not added:
        return task
    installed = {d.name for d in discovery.installed_detectors() if d.detector_class is not None}
    unknown = [n for n in added if n not in installed]
    if unknown:
        raise PluginError(f"--detectors: {unknown[0]!r} is neither a detector of task {task.task!r} "
                          f"(configured: {', '.join(configured) or 'none'}) nor an installed detector plugin "
                          f"(installed: {', '.join(sorted(installed)) or 'none'})")
    for name in added:
        log.info(f"task {task.task!r} does not configure {name!r}; fitting it with the plugin's default settings")
    specs = [*task.detectors, *(DetectorSpec(type=n) for n in added)]
    return task.model_copy(update={"detectors": specs})


def detectors_for(task: TaskModel, only: Sequence[str] | None = None) -> tuple[TaskModel, list[Detector]]:
    """The task (with installed plugins ``only`` names added) and its detectors to fit (all, or ``only``)."""
    if only:
        task = with_installed_detectors(task, only)
    if not task.detectors:
        raise PluginError(f"task {task.task!r} configures no detectors (add a 'detectors:' list to its YAML)")
    return task, build_detectors(task, only=only or None)


def fit_task(task: TaskModel, trials_dir: str | Path, out: str | Path, *,
             detectors: Sequence[Detector] | None = None, target_fpr: float = DEFAULT_TARGET_FPR,
             action_predictor: str | None = None, progress: bool = True,
             data: FitData | None = None, fail_fast: bool = False, force: bool = False,
             target_trial_fpr: float | None = None, engine: Engine = SERIAL,
             cache: str | Path | bool | None = None, strict: bool = False) -> FitResult:
    """Fit and calibrate detectors on the trials of ``trials_dir`` and write the models folder ``out``.

    ``detectors``: built detectors to fit (default: every detector the task
    configures). ``action_predictor``: an entry point of
    ``taskmon.action_predictors`` to train for trials without an action
    timeline. ``data``: the trials of ``trials_dir`` already chosen by
    :func:`select_trials` (not to load them twice). Notes and warnings are
    logged and returned in the result. A trial that fails to load is left out
    and listed in ``result.data.skipped`` (``fail_fast``: raise instead).
    ``engine``: where the per-trial feature extraction runs
    (:mod:`taskmon.pipeline.engine`); ``cache``: the disk feature cache
    (:func:`taskmon.features.disk.open_cache`: None the default location,
    ``False`` none; a second fit of the same trials reads its features).
    A non-empty ``out`` is refused unless ``force`` (a models folder of an
    earlier fit is then replaced whole); a run into a folder another run is
    writing is refused (:func:`taskmon.atomic.output_lock`).
    ``target_trial_fpr``: calibrate in trial mode at this target for every
    detector and the fused alarm (overrides the YAML's ``target_trial_fpr``;
    None: as the YAML says, frame mode where it says nothing).

    Each YAML expectation a nominal training trial violates is a warning
    naming the trial, the action and the time (``result.violations``);
    ``strict`` makes them a :class:`TaskModelError` at the expectations'
    lines, and nothing is written.
    """
    if not 0.0 <= target_fpr < 1.0:
        raise TaskmonError(f"target_fpr must be in [0, 1), got {target_fpr}")
    if target_trial_fpr is not None and not 0.0 <= target_trial_fpr < 1.0:
        raise TaskmonError(f"target_trial_fpr must be in [0, 1), got {target_trial_fpr}")
    chosen = list(detectors) if detectors is not None else detectors_for(task)[1]
    if not chosen:
        raise PluginError(f"task {task.task!r}: no detectors to fit")
    out = Path(out)
    refuse_earlier_models(out, force)  # before any long work
    if data is None:
        data = select_trials(trials_dir, fail_fast=fail_fast)
    # the folder is built under a temporary name and renamed into place: a fit that fails or is killed
    # leaves the earlier models as they were, and --force leaves no stale file of them
    with output_lock(out, "taskmon fit"), atomic_folder(out, replace=True) as folder:
        result = _fit_into(task, trials_dir, Path(folder), chosen, data, target_fpr, action_predictor, progress,
                           target_trial_fpr, engine, open_cache(cache), strict)
    result.models_path = out / MODELS_FILE
    return result


def refuse_earlier_models(out: Path, force: bool) -> None:
    """A non-empty ``out`` is refused unless ``force`` and it is a taskmon models folder (replaced whole)."""
    if out.exists() and not out.is_dir():
        raise ModelFileError(f"{out}: exists and is not a folder")
    if not out.is_dir() or not any(out.iterdir()):
        return
    if not (out / MODELS_FILE).exists():
        raise ModelFileError(f"{out}: not empty and not a taskmon models dir; choose an empty or new folder")
    prepare_models_dir(out)  # a foreign or newer models.json is refused with its own reason
    if not force:
        raise ModelFileError(f"{out}: holds the models of an earlier fit; pass --force to replace them whole, "
                             f"or choose another --out")


def _fit_into(task: TaskModel, trials_dir: str | Path, folder: Path, chosen: Sequence[Detector], data: FitData,
              target_fpr: float, action_predictor: str | None, progress: bool,
              target_trial_fpr: float | None = None, engine: Engine = SERIAL,
              cache: DiskCache | None = None, strict: bool = False) -> FitResult:
    notes = list(data.notes)
    warnings: list[str] = []
    for note in data.notes:
        log.info(note)

    predictor_entry = None
    seen = {id(t) for t in data.labelled_train}
    everything = data.labelled_train + [t for t in data.calibration if id(t) not in seen]
    if action_predictor:
        from taskmon.tracking.predictor import (
            fill_missing_timeline,
            fit_action_predictor,
            load_action_predictor,
        )

        predictor_entry = fit_action_predictor(task, everything, action_predictor, folder / "action_predictor")
        predictor = load_action_predictor(folder, predictor_entry, task)
        filled = sum(fill_missing_timeline(t, predictor) for t in everything)
        if filled:
            notes.append(f"action timelines predicted for {filled} trials")
            log.info(notes[-1])
    missing = [t.name for t in everything if t.actions is None]
    if missing:
        notes.append(f"{len(missing)} trials have no action timeline (e.g. {missing[0]}); pass "
                     f"--action-predictor to learn one")
        log.info(notes[-1])

    started = time.perf_counter()
    durations = expected_durations(task, data.nominal_train)
    log.debug("expected action durations (s): %s", durations)
    for detector in chosen:
        detector.expected_durations = dict(durations)
    stats = fit_detectors(task, chosen, data, target_fpr, progress=progress, warnings=warnings,
                          target_trial_fpr=target_trial_fpr, engine=engine, cache=cache)
    violations = nominal_violations(task, chosen, data.nominal_train)
    if violations and strict:
        raise TaskModelError("", violation_problems(task, violations))
    for violation in violations:
        log.warning(violation.message())
        warnings.append(violation.message())
    fusion = fuse_calibration(task, chosen, data, target_trial_fpr, stats, warnings)
    statistics = fit_statistics(trials_dir, data, target_fpr, stats, time.perf_counter() - started,
                                target_trial_fpr=trial_targets(task, chosen, target_trial_fpr)[0], fusion=fusion)
    held_out = [t for t in data.labelled_train if t.name in data.val_names] or list(data.calibration)
    identification, learned = learn_identification(task, chosen, data.labelled_train, held_out, durations)
    statistics["identification"] = learned
    path = write_models(folder, task, chosen, fit=statistics, action_predictor=predictor_entry,
                        expected_durations=durations)
    write_identification(folder, identification)
    return FitResult(models_path=path, detectors=chosen, statistics=statistics, expected_durations=durations,
                     data=data, notes=notes, warnings=warnings, violations=violations)
