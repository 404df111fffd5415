"""Gaussian HMM detector: how unlikely the recent sensor signals are under a model of nominal executions.

One HMM per action (``mode: per_action``, the default) or one for the whole
task whose states are conditioned on the action (``mode: per_task``: the
action's one-hot code is part of the observation, so states specialise per
action and the filter runs across action boundaries). Baum-Welch by
hmmlearn; online scoring by the scaled forward recursion of
:mod:`.forward`.

The score of a frame compares its log-likelihood with what held-out nominal
runs reach at the same progress (Park et al.): ``(mu_b - loglik) / sigma_b``.
``loglik`` is the mean log-likelihood per frame over the last ``window_s``
seconds of the action (``score: window``: local, does not accumulate the
small offsets between recording days) or the action's cumulative prefix
log-likelihood (``score: cumulative``, Park et al.'s original form). The
statistics come from cross-validation over the training trials, so they
describe trials the model has not seen, which is what it will meet.
State-occupancy bounds (Fox et al.) flag executions that linger in a state
far longer (or, at the action's end, shorter) than any nominal run did.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field
from scipy.stats import norm
from taskmon_plugins.hmm.features import FeatureLayout, FrameFeatures, Normaliser, choose_layout
from taskmon_plugins.hmm.fitting import fit_with_bic
from taskmon_plugins.hmm.forward import GaussianHMMParams, OnlineForward, prefix_logliks
from taskmon_plugins.hmm.progress import (
    OccupancyBounds,
    ProgressStats,
    fit_progress_stats,
    time_bin,
)

from taskmon.detectors.config import DetectorConfig
from taskmon.detectors.contract import (
    DEFAULT_TARGET_FPR,
    Calibration,
    Detector,
    FrameContext,
    ProgressCallback,
    Score,
    Threshold,
)
from taskmon.detectors.frames import replay_trial
from taskmon.errors import ModelFileError, TaskmonError
from taskmon.observation import ActionState
from taskmon.saved_models import TENSOR_FILE
from taskmon.tracking.durations import expected_durations
from taskmon.trial.trial import JOINT_VELOCITIES, Trial, action_segments

TASK_MODEL = -1  # key of the single model in per_task mode


@dataclass
class TrialSequence:
    """A training trial as the HMM sees it: normalised features, action per frame, times."""

    name: str
    z: np.ndarray  # (T, D) normalised
    actions: np.ndarray  # (T,) int, -1 where unknown
    times: np.ndarray  # (T,)

    def segments(self) -> list[tuple[int, int, int]]:
        """(action id, first frame, last frame) of each run of a known action (unknown ones are -1)."""
        return [(a, s, e) for a, s, e in action_segments(self.actions) if a >= 0]


@dataclass
class ActionModel:
    """Everything learned for one action (or the whole task in per_task mode)."""

    params: GaussianHMMParams
    stats: dict[int, ProgressStats] = field(default_factory=dict)  # action id -> stats
    occupancy: dict[int, OccupancyBounds] = field(default_factory=dict)
    n_states_candidates: dict[int, float] = field(default_factory=dict)
    fit_seconds: float = 0.0


class HMMConfig(DetectorConfig):
    """Settings of the ``hmm`` detector."""

    mode: Literal["per_action", "per_task"] = Field(default="per_action", description=(
        "per_action: one HMM per action; per_task: one HMM whose states are conditioned on the action."))
    n_states: int | list[int] | Literal["bic"] = Field(default=5, description=(
        "Hidden states: an integer, a list of candidates (BIC picks), or bic (3, 5, 8)."))
    n_iter: int = Field(default=30, ge=1, description="EM iterations.")
    min_covar: float = Field(default=0.05, gt=0, description="Variance floor in normalised units.")
    seed: int = Field(default=0, description="Seed of the EM initialisation.")
    signals: list[str] | None = Field(default=None, description=(
        "Signal families (wrench, wrench_hp, gripper, joint_velocities, joint_speed, flow); "
        "null: wrench, wrench_hp, gripper, joint_speed, flow."))
    joints: list[str] | None = Field(default=None, description=(
        "Joint names for joint velocities; null: every joint that moved in training."))
    tare: bool = Field(default=True, description="Subtract the force-torque reading at the start of the trial.")
    tare_s: float = Field(default=0.5, ge=0, description="Seconds averaged for the tare.")
    hp_s: float = Field(default=0.2, gt=0, description="Time constant of the wrench high-pass (wrench_hp), s.")
    score: Literal["window", "cumulative"] = Field(default="window", description=(
        "window: log-likelihood over the last window_s; cumulative: since the action started."))
    window_s: float = Field(default=1.0, gt=0, description="Scoring window in seconds.")
    threshold: Literal["progress", "fixed"] = Field(default="progress", description=(
        "progress: calibrated thresholds per progress bin (Park et al.); fixed: fixed_threshold."))
    fixed_threshold: float = Field(default=4.0, description="Threshold in z units, for threshold: fixed.")
    progress_by: Literal["time", "states"] = Field(default="time", description=(
        "time: elapsed-fraction bins; states: state-posterior clusters."))
    progress_bins: int = Field(default=10, ge=1, description="Progress bins of the thresholds.")
    sigma_floor: float = Field(default=0.05, ge=0, description="Floor of the per-bin spread.")
    cv_folds: int = Field(default=5, ge=0, description="Cross-validation folds for the calibration maxima.")
    margin: float = Field(default=0.25, description="Calibrated thresholds are raised by this fraction.")
    calibrate_with_training: bool = Field(default=True, description=(
        "Add the training trials' cross-validated maxima to the calibration."))
    occupancy: bool = Field(default=True, description="Also score state occupancy longer than nominal.")
    occupancy_margin: float = Field(default=0.5, ge=0, description="Fraction above the nominal occupancy tolerated.")
    occupancy_slack_s: float = Field(default=1.0, ge=0, description="Seconds above the nominal occupancy tolerated.")
    actions: list[str] | None = Field(default=None, description=(
        "Action names to model; null: every action with training frames."))
    task_action_weight: float = Field(default=3.0, description="per_task: scale of the action one-hot code.")


class HMMDetector(Detector):
    """Gaussian HMM of nominal executions with progress-conditioned thresholds."""

    name: ClassVar[str] = "hmm"
    version: ClassVar[str] = "1"
    modalities: ClassVar[tuple[str, ...]] = ("wrench", "gripper", "joints")
    #: optical flow enters the model when the task has video and the flow feature is installed
    optional_modalities: ClassVar[tuple[str, ...]] = ("video",)
    per_action_thresholds: ClassVar[bool] = True
    #: one or two nominal executions leave the states' spreads unmeasured, so every new execution looks
    #: anomalous (fitted on one BIRL bag it flags all 8 of another recording day's): fit warns below this
    recommended_nominal_trials: ClassVar[int] = 3

    config_model: ClassVar[type[DetectorConfig]] = HMMConfig
    config: HMMConfig

    def __init__(self, task: Any, config: Mapping[str, Any] | None = None,
                 instance_name: str | None = None) -> None:
        super().__init__(task, config, instance_name)
        self.layout: FeatureLayout | None = None
        self.normaliser: Normaliser | None = None
        self.models: dict[int, ActionModel] = {}
        self.action_ids: list[int] = []
        self.durations: dict[int, float] = {}
        self.window_frames = 1
        self.fit_info: dict[str, Any] = {}
        self.oof_maxima: dict[str, dict[int, list[float]]] = {}
        self.oof_frame_median: dict[int, float] = {}
        self._features: FrameFeatures | None = None
        self._state: _OnlineState | None = None
        self._declare_inputs()

    def _declare_inputs(self) -> None:
        """Modalities (:meth:`needed_modalities`) and features this instance reads: the monitor skips a detector
        whose needed inputs are missing, so it must not claim a stream it does not use (the gripper, when
        only the wrench is modelled)."""
        if self.layout is None:
            wanted = set(self.config.get("signals") or ["wrench", "gripper", "joint_speed", "flow"])
        else:
            wanted = set(self.layout.families)
        modalities = []
        if wanted & {"wrench", "wrench_hp"}:
            modalities.append("wrench")
        if "gripper" in wanted:
            modalities.append("gripper")
        if wanted & {"joint_velocities", "joint_speed"}:
            modalities.append("joints")
        if "flow" in wanted and (self.layout is not None and self.layout.use_flow):
            modalities.append("video")
        self._needed = tuple(m for m in modalities if m in self.task.modalities)
        self.features = ("flow",) if self.layout is not None and self.layout.use_flow else ()

    def needed_modalities(self) -> tuple[str, ...]:
        return self._needed

    # -- features -------------------------------------------------------------------------------
    @property
    def needs_flow(self) -> bool:
        return bool(self.layout and self.layout.use_flow)

    def _flow_installed(self) -> bool:
        from taskmon.features.cache import feature_classes

        return "flow" in feature_classes()

    def _raw_features(self, trial: Trial) -> np.ndarray:
        assert self.layout is not None
        extractor = FrameFeatures(self.layout, bool(self.config["tare"]), float(self.config["tare_s"]))
        features = ["flow"] if self.layout.use_flow else []
        rows = [extractor.vector(context.observation, context.features if features else None)
                for context in replay_trial(self.task, trial, features=features,
                                            expected_durations=self.expected_durations,
                                            with_frames=self.layout.use_flow)]
        return np.array(rows).reshape(trial.n_frames, len(self.layout.names))

    def _model_input(self, z: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """per_task mode appends the action's one-hot code (states become action-conditioned)."""
        if self.config["mode"] != "per_task":
            return z
        onehot = np.zeros((len(z), len(self.action_ids)))
        for j, a in enumerate(self.action_ids):
            onehot[actions == a, j] = float(self.config["task_action_weight"])
        return np.concatenate([z, onehot], axis=1)

    # -- fitting --------------------------------------------------------------------------------------
    def fit(self, trials: Sequence[Trial], progress: ProgressCallback | None = None) -> None:
        begin = time.perf_counter()
        trials = [t for t in trials if t.n_frames > 0]
        if not trials:
            raise TaskmonError(f"{self.instance_name}: no trials with frames to fit on")
        if any(t.actions is None for t in trials):
            missing = [t.name for t in trials if t.actions is None]
            raise TaskmonError(f"{self.instance_name}: trials without an action timeline: {missing[:5]} "
                               "(the HMM is conditioned on the action)")
        joint_names = trials[0].joint_names
        spread = None
        jv = [t.per_frame(JOINT_VELOCITIES) for t in trials]
        if all(v is not None and v.shape[1] == len(joint_names) for v in jv) and joint_names:
            spread = np.nanstd(np.concatenate(jv), axis=0)
        flow = "video" in self.task.modalities and all(t.has_video for t in trials) and self._flow_installed()
        self.layout = choose_layout(self.task.modalities, self.config, joint_names, spread, flow)
        if not self.layout.names:
            raise TaskmonError(f"{self.instance_name}: no usable signal (task modalities {self.task.modalities}, "
                               f"signals {self.config['signals']})")
        self._declare_inputs()
        raw = [self._raw_features(t) for t in trials]
        self.normaliser = Normaliser.fit(np.concatenate(raw), self.layout)
        wanted = self.config.get("actions")
        known = {a.id for a in self.task.actions}
        if wanted:
            ids = []
            for name in wanted:
                action = self.task.action_by_name(name)
                if action is None:
                    raise TaskmonError(f"{self.instance_name}: config 'actions' names unknown action {name!r}")
                ids.append(action.id)
            known = set(ids)
        sequences = []
        for t, r in zip(trials, raw):
            actions = np.where(np.isin(t.actions, list(known)), t.actions, -1).astype(int)
            sequences.append(TrialSequence(t.name, self.normaliser(r), actions, t.frame_times))
        self.action_ids = sorted({a for s in sequences for a, _, _ in s.segments()})
        self.durations = expected_durations(self.task, trials, action_ids=known)
        fps = np.median([t.fps for t in trials if np.isfinite(t.fps)] or [30.0])
        self.window_frames = max(1, int(round(float(self.config["window_s"]) * fps)))

        n_states = self.config["n_states"]
        if n_states == "bic":
            n_states = [3, 5, 8]
        steps = len(self._model_keys()) * (2 + min(int(self.config["cv_folds"]), len(sequences)))
        done = 0

        def tick() -> None:
            nonlocal done
            done += 1
            if progress:
                progress(done, steps)

        # 1. the final models on every trial (BIC picks the number of states here)
        self.models = {}
        for key in self._model_keys():
            fitted = fit_with_bic(self._training_sequences(sequences, key), n_states, seed=int(self.config["seed"]),
                                  n_iter=int(self.config["n_iter"]), min_covar=float(self.config["min_covar"]))
            self.models[key] = ActionModel(fitted.params, n_states_candidates=fitted.candidates,
                                           fit_seconds=fitted.seconds)
            tick()
        # 2. cross-validated log-likelihoods: what the model scores on nominal trials it has not seen
        folds = min(int(self.config["cv_folds"]), len(sequences))
        oof: dict[str, dict[int, list[tuple[np.ndarray, np.ndarray, np.ndarray]]]] = {}
        if folds >= 2:
            for f in range(folds):
                held = [s for i, s in enumerate(sequences) if i % folds == f]
                rest = [s for i, s in enumerate(sequences) if i % folds != f]
                for key, model in self.models.items():
                    k = model.params.n_states
                    fold_fit = fit_with_bic(self._training_sequences(rest, key), k, seed=int(self.config["seed"]),
                                            n_iter=int(self.config["n_iter"]),
                                            min_covar=float(self.config["min_covar"]))
                    for s in held:
                        for a, values, bins in self._sequence_values(fold_fit.params, s, key, model.stats):
                            oof.setdefault(s.name, {}).setdefault(a, []).append((values, bins, np.zeros(0)))
                    tick()
        else:  # one trial: in-sample statistics are all there is
            for s in sequences:
                for key, model in self.models.items():
                    for a, values, bins in self._sequence_values(model.params, s, key, model.stats):
                        oof.setdefault(s.name, {}).setdefault(a, []).append((values, bins, np.zeros(0)))
        # 3. progress statistics from the held-out values
        n_bins = self._n_bins()
        for a in self.action_ids:
            values = [v for per in oof.values() for (v, _, _) in per.get(a, [])]
            bins = [b for per in oof.values() for (_, b, _) in per.get(a, [])]
            if not values:
                continue
            stats = fit_progress_stats(np.concatenate(values), np.concatenate(bins), n_bins,
                                       self.config["progress_by"], float(self.config["sigma_floor"]))
            self.models[self._key(a)].stats[a] = stats
        # 4. held-out maxima per action execution (the calibration's raw material) and occupancy bounds
        self.oof_maxima = {}
        medians: dict[int, list[np.ndarray]] = {}
        for name, per in oof.items():
            for a, runs in per.items():
                stats = self.models[self._key(a)].stats.get(a)
                if stats is None:
                    continue
                for values, bins, _ in runs:
                    z = np.asarray(stats.z(values, bins))
                    self.oof_maxima.setdefault(name, {}).setdefault(a, []).append(float(np.max(z)))
                    medians.setdefault(a, []).append(z)
        self.oof_frame_median = {a: float(np.median(np.concatenate(v))) for a, v in medians.items()}
        for key, model in self.models.items():
            counts: dict[int, list[np.ndarray]] = {}
            for s in sequences:
                for a, occ in self._occupancy_counts(model.params, s, key):
                    counts.setdefault(a, []).append(occ)
            model.occupancy = {a: OccupancyBounds(np.min(c, axis=0), np.max(c, axis=0)) for a, c in counts.items()}
            tick()
        self.fit_info = {
            "trials": len(sequences),
            "frames": int(sum(len(s.z) for s in sequences)),
            "features": list(self.layout.names),
            "seconds": round(time.perf_counter() - begin, 3),
            "baum_welch_seconds": round(sum(m.fit_seconds for m in self.models.values()), 3),
            "n_states": {str(k): m.params.n_states for k, m in self.models.items()},
            "bic": {str(k): {str(n): round(b, 1) for n, b in m.n_states_candidates.items()}
                    for k, m in self.models.items()},
            "cv_folds": folds,
        }
        self.fitted = True

    def _model_keys(self) -> list[int]:
        return [TASK_MODEL] if self.config["mode"] == "per_task" else list(self.action_ids)

    def _key(self, action_id: int) -> int:
        return TASK_MODEL if self.config["mode"] == "per_task" else action_id

    def _n_bins(self) -> int:
        if self.config["progress_by"] == "states":
            return max(m.params.n_states for m in self.models.values())
        return int(self.config["progress_bins"]) + 1

    def _training_sequences(self, sequences: Sequence[TrialSequence], key: int) -> list[np.ndarray]:
        if key == TASK_MODEL:
            out = []
            for s in sequences:
                keep = s.actions >= 0
                out.append(self._model_input(s.z[keep], s.actions[keep]))
            return out
        return [s.z[st:en + 1] for s in sequences for a, st, en in s.segments() if a == key]

    def _sequence_values(self, params: GaussianHMMParams, s: TrialSequence, key: int,
                         stats: Mapping[int, ProgressStats]) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """(action, loglik values per frame, progress bin per frame) for each execution in a trial."""
        out = []
        if key == TASK_MODEL:
            keep = np.flatnonzero(s.actions >= 0)
            inc, post = prefix_logliks(params, self._model_input(s.z[keep], s.actions[keep]))
            full_inc = np.full(len(s.z), np.nan)
            full_inc[keep] = inc
            full_post = np.zeros((len(s.z), params.n_states))
            full_post[keep] = post
            for a, st, en in s.segments():
                values = self._values_from_increments(full_inc[st:en + 1], np.nancumsum(full_inc)[st:en + 1],
                                                      np.nancumsum(full_inc)[st - 1] if st > 0 else 0.0)
                out.append((a, values, self._bins(a, s.times[st:en + 1] - s.times[st], full_post[st:en + 1])))
            return out
        for a, st, en in s.segments():
            if a != key:
                continue
            inc, post = prefix_logliks(params, s.z[st:en + 1])
            values = self._values_from_increments(inc, np.cumsum(inc), 0.0)
            out.append((a, values, self._bins(a, s.times[st:en + 1] - s.times[st], post)))
        return out

    def _values_from_increments(self, inc: np.ndarray, cumulative: np.ndarray, before: float) -> np.ndarray:
        """The scored quantity per frame: window mean of increments, or the action's prefix log-likelihood."""
        if self.config["score"] == "cumulative":
            return cumulative - before
        w = self.window_frames
        c = np.concatenate([[0.0], np.cumsum(inc)])
        idx = np.arange(1, len(inc) + 1)
        lo = np.maximum(idx - w, 0)
        return (c[idx] - c[lo]) / (idx - lo)

    def _bins(self, action_id: int, elapsed: np.ndarray, posteriors: np.ndarray) -> np.ndarray:
        if self.config["progress_by"] == "states":
            return np.argmax(posteriors, axis=1)
        return np.asarray(time_bin(elapsed / self.durations.get(action_id, 1.0), int(self.config["progress_bins"])))

    def _occupancy_counts(self, params: GaussianHMMParams, s: TrialSequence,
                          key: int) -> list[tuple[int, np.ndarray]]:
        out = []
        if key == TASK_MODEL:
            keep = np.flatnonzero(s.actions >= 0)
            _, post = prefix_logliks(params, self._model_input(s.z[keep], s.actions[keep]))
            states = np.full(len(s.z), -1)
            states[keep] = np.argmax(post, axis=1)
            for a, st, en in s.segments():
                out.append((a, np.bincount(states[st:en + 1], minlength=params.n_states).astype(float)))
            return out
        for a, st, en in s.segments():
            if a == key:
                _, post = prefix_logliks(params, s.z[st:en + 1])
                out.append((a, np.bincount(np.argmax(post, axis=1), minlength=params.n_states).astype(float)))
        return out

    # -- calibration -----------------------------------------------------------------------------------
    def calibrate(self, nominal_trials: Sequence[Trial], target_fpr: float = DEFAULT_TARGET_FPR) -> Calibration:
        """Per-action thresholds on the maximum score of each nominal action execution.

        The target false-positive rate is per action execution (an alarm
        anywhere in a nominal execution is one false positive), which is what
        an operator experiences; a per-frame quantile would alarm in nearly
        every trial. Trials the detector was fitted on contribute their
        cross-validated scores; with ``calibrate_with_training`` (default)
        they are used beside the given trials, because a validation split of
        two or three trials alone says little about the tail. With few executions the empirical quantile is
        the maximum, so the threshold is the larger of it and a normal fit
        (mean + z_(1-fpr) sd of the maxima), raised by ``margin``.
        """
        if not self.fitted:
            raise TaskmonError(f"{self.instance_name}: calibrate called before fit")
        if self.config["threshold"] == "fixed":
            t = float(self.config["fixed_threshold"])
            self.calibration = Calibration(Threshold(t, max(t, 1e-6)), target_fpr=target_fpr)
            return self.calibration
        maxima: dict[int, list[float]] = {}
        medians: dict[int, list[float]] = {}
        given = {t.name for t in nominal_trials}
        extra = sorted(self.oof_maxima) if self.config["calibrate_with_training"] else []
        for name in [*extra, *(n for n in given if n in self.oof_maxima and n not in extra)]:
            for a, values in self.oof_maxima[name].items():
                maxima.setdefault(a, []).extend(values)
                medians.setdefault(a, []).append(self.oof_frame_median.get(a, 0.0))
        for trial in nominal_trials:
            if trial.name in self.oof_maxima:
                continue
            for a, values in self._trial_scores(trial).items():
                for run in values:
                    maxima.setdefault(a, []).append(float(np.max(run)))
                    medians.setdefault(a, []).append(float(np.median(run)))
        z_q = float(norm.ppf(1.0 - min(max(target_fpr, 1e-6), 0.5)))
        margin = float(self.config["margin"])
        per_action: dict[int, Threshold] = {}
        for a, m in maxima.items():
            m_arr = np.asarray(m)
            empirical = float(np.quantile(m_arr, 1.0 - target_fpr, method="higher"))
            parametric = float(m_arr.mean() + z_q * m_arr.std(ddof=1)) if len(m_arr) > 2 else empirical
            base = max(empirical, parametric)
            median = float(np.median(medians.get(a, [0.0])))
            threshold = base + margin * max(base - median, 1.0)
            per_action[a] = Threshold(threshold, max(threshold - median, 1e-6))
        if per_action:
            default = max(per_action.values(), key=lambda t: t.threshold)
        else:
            default = Threshold(float(self.config["fixed_threshold"]), float(self.config["fixed_threshold"]))
        self.calibration = Calibration(default, per_action, target_fpr)
        return self.calibration

    def _trial_scores(self, trial: Trial) -> dict[int, list[np.ndarray]]:
        """Raw frame scores of one trial, grouped per action execution (by replaying the online path)."""
        from taskmon.detectors.contract import replay

        runs: dict[int, list[np.ndarray]] = {}
        current: tuple[int | None, list[float]] = (None, [])
        for action_id, raw in replay(self, trial, with_frames=self.needs_flow):
            if action_id != current[0]:
                if current[0] is not None and current[1]:
                    runs.setdefault(current[0], []).append(np.array(current[1]))
                current = (action_id, [])
            if raw is not None:
                current[1].append(raw.value if isinstance(raw, Score) else float(raw))
        if current[0] is not None and current[1]:
            runs.setdefault(current[0], []).append(np.array(current[1]))
        return runs

    # -- online scoring ----------------------------------------------------------------------------------
    def reset(self) -> None:
        if self.layout is not None:
            self._features = FrameFeatures(self.layout, bool(self.config["tare"]), float(self.config["tare_s"]))
        self._state = None

    def score_frame(self, context: FrameContext) -> Score | None:
        if not self.fitted or self.layout is None or self.normaliser is None:
            return None
        if self._features is None:
            self.reset()
        assert self._features is not None
        x = self._features.vector(context.observation, context.features if self.needs_flow else None)
        action = context.action
        if action.id is None or action.id not in self.action_ids:
            if self.config["mode"] == "per_task":
                self._state = None
            return None
        z = self.normaliser(x)
        model = self.models.get(self._key(action.id))
        stats = model.stats.get(action.id) if model else None
        if model is None or stats is None:
            return None
        if self._state is None or self._state.action_key != (action.id, action.start_time):
            per_task = self.config["mode"] == "per_task"
            carried = self._state.forward if (per_task and self._state is not None) else None
            self._state = _OnlineState((action.id, action.start_time), carried or OnlineForward(model.params),
                                       np.zeros(model.params.n_states), self.window_frames)
        state = self._state
        inc = state.forward.step(self._model_input(z[None, :], np.array([action.id]))[0])
        value = state.absorb(inc, self.config["score"] == "cumulative")
        alpha = state.forward.alpha
        assert alpha is not None
        k = int(np.argmax(alpha))
        state.counts[k] += 1
        elapsed = context.time - action.start_time
        fraction = elapsed / self.durations.get(action.id, 1.0)
        b = k if self.config["progress_by"] == "states" else int(time_bin(fraction, int(self.config["progress_bins"])))
        b = min(b, stats.n_bins - 1)
        score = float(stats.z(value, b))
        details: dict[str, Any] = {"loglik": round(value, 4), "expected": round(float(stats.mu[b]), 4),
                                   "spread": round(float(stats.sigma[b]), 4), "state": k,
                                   "progress": round(float(fraction), 3)}
        evidence = None
        occupancy = model.occupancy.get(action.id) if self.config["occupancy"] else None
        if occupancy is not None:
            slack = float(self.config["occupancy_slack_s"]) * self.window_frames / max(float(self.config["window_s"]),
                                                                                      1e-6)
            excess, state_k = occupancy.excess(state.counts, float(self.config["occupancy_margin"]), slack)
            if excess > 0 and self.calibration is not None:
                threshold = self.calibration.for_action(action.id)
                lifted = threshold.threshold + excess * threshold.scale
                if lifted > score:
                    score = lifted
                    details["occupancy_state"] = state_k
                    evidence = (f"{action.name}: stayed {int(state.counts[state_k])} frames in HMM state {state_k}, "
                                f"nominal at most {int(occupancy.high[state_k])}")
        if evidence is None:
            worst = self._worst_signals(model.params, z, action.id, k)
            details["signals"] = worst
            names = ", ".join(f"{n} ({d:+.1f} sd)" for n, d in worst)
            evidence = (f"{action.name}: log-likelihood {value:.2f} per frame, nominal {stats.mu[b]:.2f} "
                        f"+- {stats.sigma[b]:.2f} at {min(fraction, 1.5) * 100:.0f}% of the action; "
                        f"most unusual: {names}")
        return Score(value=score, evidence=evidence, details=details)

    def _worst_signals(self, params: GaussianHMMParams, z: np.ndarray, action_id: int,
                       state: int) -> list[tuple[str, float]]:
        assert self.layout is not None
        x = self._model_input(z[None, :], np.array([action_id]))[0]
        dev = (x - params.means[state]) / np.sqrt(params.covars[state])
        dev = dev[: len(self.layout.names)]
        order = np.argsort(-np.abs(dev))[:3]
        return [(self.layout.names[i], round(float(dev[i]), 2)) for i in order]

    def action_ended(self, action: ActionState, context: FrameContext) -> Score | None:
        """Occupancy shortfall: a state every nominal execution spent time in was (nearly) skipped."""
        state = self._state
        if (not self.config["occupancy"] or state is None or action.id is None
                or state.action_key[0] != action.id or self.calibration is None):
            return None
        model = self.models.get(self._key(action.id))
        occupancy = model.occupancy.get(action.id) if model else None
        if occupancy is None:
            return None
        slack = float(self.config["occupancy_slack_s"]) * self.window_frames / max(float(self.config["window_s"]), 1e-6)
        gap, k = occupancy.shortfall(state.counts, float(self.config["occupancy_margin"]), slack)
        threshold = self.calibration.for_action(action.id)
        if gap <= 0:
            return Score(value=threshold.threshold - threshold.scale, details={"occupancy": "within bounds"})
        return Score(value=threshold.threshold + gap * threshold.scale,
                     evidence=f"{action.name}: only {int(state.counts[k])} frames in HMM state {k}, "
                              f"nominal at least {int(occupancy.low[k])}",
                     details={"occupancy_state": k})

    # -- persistence ---------------------------------------------------------------------------------------
    def state_tensors(self) -> dict[str, np.ndarray]:
        if not self.fitted or self.normaliser is None:
            return {}
        out: dict[str, np.ndarray] = {"norm.center": self.normaliser.center, "norm.scale": self.normaliser.scale}
        for key, m in self.models.items():
            p = f"model{key}."
            out[p + "startprob"] = m.params.startprob
            out[p + "transmat"] = m.params.transmat
            out[p + "means"] = m.params.means
            out[p + "covars"] = m.params.covars
            for a, s in m.stats.items():
                out[p + f"stats{a}.mu"] = s.mu
                out[p + f"stats{a}.sigma"] = s.sigma
            for a, o in m.occupancy.items():
                out[p + f"occupancy{a}.low"] = o.low
                out[p + f"occupancy{a}.high"] = o.high
        return out

    def load_state_tensors(self, tensors: Mapping[str, np.ndarray]) -> None:
        self._tensors = dict(tensors)

    def extra_state(self) -> dict[str, Any]:
        if not self.fitted or self.layout is None:
            return {}
        return {
            "layout": self.layout.to_json(),
            "action_ids": self.action_ids,
            "model_keys": list(self.models),
            "model_actions": {str(k): sorted(m.stats) for k, m in self.models.items()},
            "durations": {str(a): d for a, d in self.durations.items()},
            "window_frames": self.window_frames,
            "oof_maxima": {n: {str(a): v for a, v in per.items()} for n, per in self.oof_maxima.items()},
            "oof_frame_median": {str(a): v for a, v in self.oof_frame_median.items()},
            "fit": self.fit_info,
        }

    def load_extra_state(self, state: Mapping[str, Any]) -> None:
        tensors = getattr(self, "_tensors", {})
        if not state:
            self.fitted = False
            return
        try:
            self.layout = FeatureLayout.from_json(state["layout"])
            self.action_ids = [int(a) for a in state["action_ids"]]
            self.durations = {int(a): float(d) for a, d in state["durations"].items()}
            self.window_frames = int(state["window_frames"])
            self.oof_maxima = {n: {int(a): list(v) for a, v in per.items()} for n, per in state["oof_maxima"].items()}
            self.oof_frame_median = {int(a): float(v) for a, v in state["oof_frame_median"].items()}
            self.fit_info = dict(state.get("fit") or {})
            self.normaliser = Normaliser(np.asarray(tensors["norm.center"]), np.asarray(tensors["norm.scale"]))
            self.models = {}
            for key in state["model_keys"]:
                p = f"model{int(key)}."
                params = GaussianHMMParams(*(np.asarray(tensors[p + n], dtype=np.float64)
                                             for n in ("startprob", "transmat", "means", "covars")))
                model = ActionModel(params)
                for a in state["model_actions"][str(key)]:
                    model.stats[int(a)] = ProgressStats(np.asarray(tensors[p + f"stats{a}.mu"]),
                                                        np.asarray(tensors[p + f"stats{a}.sigma"]),
                                                        self.config["progress_by"])
                    if p + f"occupancy{a}.low" in tensors:
                        model.occupancy[int(a)] = OccupancyBounds(np.asarray(tensors[p + f"occupancy{a}.low"]),
                                                                  np.asarray(tensors[p + f"occupancy{a}.high"]))
                self.models[int(key)] = model
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelFileError(f"{self.instance_name}: saved HMM state is incomplete ({exc!r}); refit") from None
        _check_saved_shapes(tensors, len(self.layout.names))
        self._declare_inputs()
        self.reset()


def _check_saved_shapes(tensors: Mapping[str, np.ndarray], n_features: int) -> None:
    """Every saved array has the shape the layout (D features) and its model's state count (K) imply."""
    def expect(key: str, shape: tuple[int, ...]) -> None:
        got = tuple(np.shape(tensors[key]))
        if got != shape:
            raise ModelFileError(f"{TENSOR_FILE}: tensor {key!r} has shape {got}, expected {shape} "
                                 f"(from the saved feature layout and state count); refit")

    expect("norm.center", (n_features,))
    expect("norm.scale", (n_features,))
    for key in sorted(k for k in tensors if k.endswith(".startprob")):
        prefix = key.removesuffix("startprob")
        k = int(np.shape(tensors[key])[0]) if np.ndim(tensors[key]) == 1 else -1
        expect(key, (k,))
        expect(prefix + "transmat", (k, k))
        expect(prefix + "means", (k, n_features))
        expect(prefix + "covars", (k, n_features))
        for name in tensors:
            if name.startswith(prefix + "stats") and name.endswith(".mu"):
                bins = tuple(np.shape(tensors[name]))
                expect(name, bins[:1] if len(bins) >= 1 else (1,))
                expect(name.removesuffix("mu") + "sigma", bins[:1])
            if name.startswith(prefix + "occupancy") and name.endswith((".low", ".high")):
                expect(name, (k,))


class _OnlineState:
    """The forward filter and window of the action execution being scored."""

    def __init__(self, action_key: tuple[int, float], forward: OnlineForward, counts: np.ndarray,
                 window: int) -> None:
        self.action_key = action_key
        self.forward = forward
        self.counts = counts
        self.window = window
        self.increments: list[float] = []
        self.total = 0.0

    def absorb(self, increment: float, cumulative: bool) -> float:
        self.increments.append(increment)
        self.total += increment
        if cumulative:
            return self.total
        recent = self.increments[-self.window:]
        if len(self.increments) > 4 * self.window:
            del self.increments[: -self.window]
        return float(sum(recent) / len(recent))
