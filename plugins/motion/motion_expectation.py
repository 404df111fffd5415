"""Task-aware motion expectations: what should move where, and when, in each action (beyond the thesis).

The thesis' flow predictor only expects past motion to continue, so it
misses failures that show as *absent* motion (the person never approaches:
AUC-ROC 0.26). This detector learns from nominal trials, per action and per
region of interest of the task YAML (``Action.rois``, plus the whole image),
how the scene moves as a function of the action's progress:

- per frame, the motion of the region after camera compensation (the
  registered camera motion subtracted) and with the robot body masked out:
  mean magnitude, fraction of moving pixels, a high quantile of the
  magnitude (a small falling object barely changes the mean) and the mean
  flow vector (direction);
- per progress bin (elapsed time over the action's nominal median
  duration), the mean and spread of those statistics and of the motion
  accumulated since the action began.

At run time it flags *unexpected* motion (magnitude or direction far above
what nominal trials show at this point of the action: a falling book) and
*missing* motion (accumulated motion far below the nominal amount by this
point: nobody came to take the object). ``Action.motions.scene`` refines it
per region: ``none`` checks only for unexpected motion, ``some`` checks both
and ``any`` skips the region; regions not listed are checked both ways.

Two refinements make missing motion visible for as long as it lasts:

- past the action's nominal duration the expected accumulated motion is
  extrapolated at the action's nominal average rate (its total over its
  duration), so an action that runs late without its motion falls further
  behind with every frame instead of settling at the nominal total (the
  person who never comes is more clearly absent after 3 s than after 1 s);
- motion still missing when an action ends is not made good by the next
  action: its deviation is carried as a floor through the following action
  (``carry_missing``; the robot retracting with an object nobody took is
  still in the failed handover).

Raw score: the largest standardised deviation (z) over regions and checks,
averaged over the last ``window`` frames (15, causal: a failure lasts, noise
flickers); the evidence names the region, the action and the numbers of the
current frame.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from pydantic import Field
from taskmon_plugins.motion.features import BodyFrame, FlowFrame, camera_flow

from taskmon.detectors.config import DetectorConfig
from taskmon.detectors.contract import (
    Detector,
    FrameContext,
    ProgressCallback,
    Score,
    ScoreDetails,
    TrialScores,
)
from taskmon.detectors.frames import replay_trial
from taskmon.errors import ModelFileError
from taskmon.features.cache import FeatureCache
from taskmon.task.model import BoxROI, ObjectROI, TaskModel
from taskmon.tracking.durations import expected_durations
from taskmon.trial.trial import Trial

WHOLE_IMAGE = "image"
STAT_NAMES = ("magnitude", "moving", "peak", "vx", "vy", "cumulative")
MAG, MOVING, PEAK, VX, VY, CUM = range(6)
# one frame as fit records it: action id, action start time, elapsed s, action name, region statistics
_Record = tuple[int | None, float, float, str | None, dict[str, np.ndarray] | None]


@dataclass
class RegionStats:
    """Per progress bin: mean and standard deviation of each statistic, and how many frames fed it."""

    mean: np.ndarray  # (bins, len(STAT_NAMES))
    std: np.ndarray  # (bins, len(STAT_NAMES))
    count: np.ndarray  # (bins,)


class MotionExpectationConfig(DetectorConfig):
    """Settings of the ``motion_expectation`` detector."""

    bins: int = Field(default=10, ge=1, description="Progress bins per action for the nominal region statistics.")
    whole_image: bool = Field(default=True, description="Also watch the whole image as one region.")
    whole_image_weight: float = Field(default=0.8, ge=0, description="Weight of the whole image's deviation.")
    moving_px: float = Field(default=0.5, ge=0, description="Per-pixel residual flow below this is noise (px).")
    floor_px: float = Field(default=0.02, ge=0, description=(
        "Added to spreads so that a perfectly still nominal region does not divide by 0 (px)."))
    reference_width: float = Field(default=320, gt=0, description=(
        "moving_px and floor_px are pixels of a frame this wide; other working widths scale them."))
    missing_weight: float = Field(default=1.0, ge=0, description="Weight of expected motion that did not happen.")
    compensate_camera: bool = Field(default=True, description="Subtract the camera's own motion from the flow.")
    smooth: float = Field(default=0.5, ge=0, lt=1, description="EMA factor on the per-frame magnitude (0: none).")
    peak_fraction: float = Field(default=0.01, gt=0, le=1, description=(
        "A region's peak is the magnitude exceeded by this fraction of its pixels."))
    window: int = Field(default=15, ge=1, description=(
        "Raw score = mean deviation over the last this many frames (causal): a failure lasts, noise flickers."))
    max_frame_deviation: float = Field(default=10.0, gt=0, description=(
        "A frame's deviation enters the window capped, so one huge frame does not hold the score up."))
    extrapolate_missing: bool = Field(default=True, description=(
        "Past the nominal duration the expected accumulated motion keeps growing at the nominal rate."))
    carry_missing: bool = Field(default=True, description="Motion still missing at an action's end floors the next "
                                "action's score.")
    calibration_folds: int = Field(default=5, ge=0, description=(
        "Calibration also scores each fold of the training trials with statistics learned without it."))


class MotionExpectationDetector(Detector):
    name: ClassVar[str] = "motion_expectation"
    version: ClassVar[str] = "1"
    modalities: ClassVar[tuple[str, ...]] = ("video",)
    features: ClassVar[tuple[str, ...]] = ("flow", "registration", "body")
    per_action_thresholds: ClassVar[bool] = False
    # per progress bin mean and spread of each region's motion: a handful of executions is too few
    recommended_nominal_trials: ClassVar[int] = 12
    config_model: ClassVar[type[DetectorConfig]] = MotionExpectationConfig
    config: MotionExpectationConfig

    def __init__(self, task: TaskModel, config: Mapping[str, Any] | None = None,
                 instance_name: str | None = None) -> None:
        super().__init__(task, config, instance_name)
        self.stats: dict[tuple[int, str], RegionStats] = {}
        self.durations: dict[int, float] = {}
        self._training: list[tuple[Trial, list[_Record]]] = []  # fit's frame statistics, for calibration
        # working width over reference_width, from the last frame seen: pixel thresholds shrink with the image
        self._scale = 1.0
        self.reset()

    # -- regions ----------------------------------------------------------------------
    def _regions(self, action_id: int | None) -> list[tuple[str, Any, str]]:
        """(name, roi or None for the whole image, expectation none|some|both) of an action."""
        out: list[tuple[str, Any, str]] = []
        if self.config["whole_image"]:
            out.append((WHOLE_IMAGE, None, "both"))
        action = next((a for a in self.task.actions if a.id == action_id), None)
        if action is None:
            return out
        expected = {m.roi: m.expected for m in action.motions.scene}
        for roi in action.rois:
            mode = {"none": "none", "some": "some", "any": "skip"}.get(expected.get(roi.name, ""), "both")
            if mode != "skip":
                out.append((roi.name, roi, mode))
        return out

    def signature_names(self) -> frozenset[str]:
        """The instance name and ``unexpected_motion:<region>`` / ``missing_motion:<region>`` of every region."""
        names = {self.instance_name}
        for action in self.task.actions:
            for region, _, mode in self._regions(action.id):
                names.add(f"unexpected_motion:{region}")
                if mode in ("some", "both"):
                    names.add(f"missing_motion:{region}")
        return frozenset(names)

    @staticmethod
    def _excluded(roi: Any, context: FrameContext, size: tuple[int, int],
                  box: tuple[int, int, int, int]) -> np.ndarray | None:
        """Inside ``box``: False where an object the region excludes lies (None when it excludes nothing)."""
        if not isinstance(roi, ObjectROI) or not roi.exclude:
            return None
        x0, y0, x1, y1 = box
        inside = np.ones((y1 - y0, x1 - x0), dtype=bool)
        for name in roi.exclude:
            cut = _objects_box([name], "xy", roi.exclude_margin, context, size)
            if cut is not None:
                inside[max(cut[1] - y0, 0):max(cut[3] - y0, 0), max(cut[0] - x0, 0):max(cut[2] - x0, 0)] = False
        return inside

    @staticmethod
    def _box(roi: Any, context: FrameContext, size: tuple[int, int]) -> tuple[int, int, int, int] | None:
        """The region at the working size, or None when it is absent or too small this frame."""
        if isinstance(roi, BoxROI):
            return _working_box(roi.box, context, size)
        if isinstance(roi, ObjectROI):
            return _objects_box(roi.objects, roi.axis, roi.margin, context, size)
        return None

    # -- per-frame statistics -------------------------------------------------------------
    def reset(self) -> None:
        window = max(int(self.config.get("window", 1)), 1)
        self._recent: deque[float] = deque(maxlen=window)
        self._recent_missing: deque[tuple[float, str, str]] = deque(maxlen=window)  # z, sentence, check
        self._carried: tuple[float, str, str] | None = None
        self._action_key: tuple[int | None, float] | None = None
        self._cumulative: dict[str, float] = {}
        self._smoothed: dict[str, float] = {}

    def _enter(self, key: tuple[int | None, float]) -> None:
        """Start of a new action execution: carry what is still missing, restart the accumulations."""
        if key == self._action_key:
            return
        if self._action_key is not None:
            self._carried = self._missing_at_end()
        self._action_key = key
        self._cumulative = {}
        self._smoothed = {}
        self._recent_missing.clear()

    def _frame_stats(self, context: FrameContext) -> dict[str, np.ndarray] | None:
        """Per region: (magnitude, vx, vy, cumulative) this frame, after compensation and masking."""
        self._enter((context.action.id, context.action.start_time))
        frame: FlowFrame | None = context.features.get("flow")
        if frame is None or frame.flow is None:
            return None
        residual = frame.flow
        if self.config["compensate_camera"]:
            explained = camera_flow(context.features)
            if explained is not None:
                residual = residual - explained
        body: BodyFrame | None = context.features.get("body")
        keep = None if body is None or body.mask.shape != residual.shape[:2] else ~body.mask
        magnitude = np.sqrt(residual[..., 0] ** 2 + residual[..., 1] ** 2)
        self._scale = frame.size[0] / float(self.config["reference_width"])
        moving = magnitude > float(self.config["moving_px"]) * self._scale
        size = frame.size
        alpha = float(self.config["smooth"])
        out: dict[str, np.ndarray] = {}
        self._boxes: dict[str, tuple[int, int, int, int]] = {}  # this frame's regions, for the report's traces
        self._size = (int(size[0]), int(size[1]))
        for name, roi, _ in self._regions(context.action.id):
            box = (0, 0, size[0], size[1]) if roi is None else self._box(roi, context, size)
            if box is None:
                continue
            self._boxes[name] = tuple(int(v) for v in box)  # type: ignore[assignment]
            x0, y0, x1, y1 = box
            region = None if keep is None else keep[y0:y1, x0:x1]
            excluded = self._excluded(roi, context, size, box)
            if excluded is not None:
                region = excluded if region is None else region & excluded
            sel = moving[y0:y1, x0:x1] if region is None else moving[y0:y1, x0:x1] & region
            area = (y1 - y0) * (x1 - x0) if region is None else max(int(region.sum()), 1)
            n_moving = int(sel.sum())
            if n_moving:
                mags = magnitude[y0:y1, x0:x1][sel]
                m = float(mags.sum() / area)
                v = residual[y0:y1, x0:x1][sel].sum(axis=0) / area
                k = max(int(round(float(self.config["peak_fraction"]) * area)), 1)
                peak = float(np.partition(mags, len(mags) - k)[len(mags) - k]) if k <= len(mags) else 0.0
            else:
                m, v, peak = 0.0, np.zeros(2), 0.0
            if alpha > 0 and name in self._smoothed:
                m = alpha * self._smoothed[name] + (1 - alpha) * m
            self._smoothed[name] = m
            self._cumulative[name] = self._cumulative.get(name, 0.0) + m
            out[name] = np.array([m, n_moving / area, peak, -float(v[0]), -float(v[1]), self._cumulative[name]])
        return out

    def _missing_at_end(self) -> tuple[float, str, str] | None:
        """The windowed missing-motion deviation of the action that just ended, if any was missing."""
        if not self.config["carry_missing"] or not self._recent_missing:
            return None
        z = float(np.mean([z for z, _, _ in self._recent_missing]))
        if z <= 0:
            return None
        return z, self._recent_missing[-1][1], self._recent_missing[-1][2]

    # -- learning --------------------------------------------------------------------------
    def fit(self, trials: Sequence[Trial], progress: ProgressCallback | None = None) -> None:
        cache = FeatureCache(self.task, self.features)
        self._training = []
        for i, trial in enumerate(trials):
            self._training.append((trial, [(context.action.id, context.action.start_time, context.action.elapsed,
                                            context.action.name, self._frame_stats(context))
                                           for context in _contexts(self, trial, cache)]))
            if progress:
                progress(i + 1, len(trials))
        self.durations, self.stats = self._learn(self._training)
        self.reset()
        self.fitted = True

    def _learn(self, training: Sequence[tuple[Trial, list[_Record]]]
               ) -> tuple[dict[int, float], dict[tuple[int, str], RegionStats]]:
        """Nominal action durations and per-bin region statistics from recorded frame statistics."""
        durations = expected_durations(self.task, [trial for trial, _ in training])
        bins = int(self.config["bins"])
        samples: dict[tuple[int, str], list[list[np.ndarray]]] = {}
        for _, records in training:
            for action_id, _, elapsed, _, stats in records:
                located = _progress_bin(durations, bins, action_id, elapsed)
                if stats is None or located is None:
                    continue
                for region, values in stats.items():
                    per_bin = samples.setdefault((int(action_id), region), [[] for _ in range(bins)])
                    per_bin[located[0]].append(values)
        learned: dict[tuple[int, str], RegionStats] = {}
        for key, per_bin in samples.items():
            mean = np.zeros((bins, len(STAT_NAMES)))
            std = np.zeros((bins, len(STAT_NAMES)))
            count = np.array([len(v) for v in per_bin], dtype=np.float64)
            for b in range(bins):
                # an empty bin borrows its nearest filled neighbour (actions that end early in some trials)
                src = b if per_bin[b] else _nearest_filled(per_bin, b)
                if src is None:
                    continue
                arr = np.array(per_bin[src])
                mean[b], std[b] = arr.mean(axis=0), arr.std(axis=0)
            learned[key] = RegionStats(mean, std, count)
        return durations, learned

    def out_of_fold_scores(self, training_trials: Sequence[Trial], folds: int) -> list[TrialScores] | None:
        """Out-of-fold scores of the trials ``fit`` saw, from the frame statistics it recorded.

        A handful of validation trials gives a threshold that swings with
        whichever trial happens to be in it (the 99th percentile of a few
        hundred frames). Right after ``fit`` the training trials' frame
        statistics are still at hand, so each of ``calibration_folds`` folds
        is scored by statistics learned without it: nominal scores of
        executions the statistics have not seen, several times as many, in
        both calibration modes (the base class then sets the threshold).
        Needs twice as many training trials as folds; fewer would make the
        folds' statistics much noisier than the final ones.
        """
        training = self._training
        folds = int(self.config["calibration_folds"])
        if folds < 2 or len(training) < 2 * folds:  # each fold still learns from most trials
            return None
        out: list[TrialScores] = []
        kept = (self.durations, self.stats)
        try:
            for k in range(folds):
                self.durations, self.stats = self._learn([t for i, t in enumerate(training) if i % folds != k])
                for i in range(k, len(training), folds):
                    trial, records = training[i]
                    out.append(TrialScores(trial, [start + elapsed for _, start, elapsed, _, _ in records],
                                           [r[0] for r in records], self._replay_records(records),
                                           out_of_fold=True))
        finally:
            self.durations, self.stats = kept
            self.reset()
        return out

    def _replay_records(self, records: Sequence[_Record]) -> list[float]:
        """The raw score of every recorded frame (NaN where it has none)."""
        self.reset()
        out: list[float] = []
        for action_id, start_time, elapsed, name, stats in records:
            self._enter((action_id, start_time))
            score = self._score_stats(stats, action_id, name, elapsed)
            out.append(float("nan") if score is None else score.value)
        return out

    # -- scoring ---------------------------------------------------------------------------
    def score_frame(self, context: FrameContext) -> Score | None:
        stats = self._frame_stats(context)
        return self._score_stats(stats, context.action.id, context.action.name, context.action.elapsed)

    def _score_stats(self, stats: dict[str, np.ndarray] | None, action_id: int | None, action_name: str | None,
                     elapsed: float) -> Score | None:
        if stats is None or action_id is None:
            return None
        located = _progress_bin(self.durations, int(self.config["bins"]), action_id, elapsed)
        if located is None:
            return None
        b, progress = located
        floor = float(self.config["floor_px"]) * self._scale
        best: tuple[float, str, str] | None = None  # z, sentence, check
        missing: list[tuple[float, str, str]] = []
        per_region: dict[str, float] = {}
        traces: list[dict[str, Any]] = []  # each region's statistic against its nominal band (report evidence)
        boxes = getattr(self, "_boxes", {})
        action = action_name or f"action {action_id}"
        for name, roi, mode in self._regions(action_id):
            if name not in stats or (int(action_id), name) not in self.stats:
                continue
            learned = self.stats[(int(action_id), name)]
            value, mean, std = stats[name], learned.mean[b], learned.std[b]
            spread = std + floor + 0.1 * np.abs(mean)
            spread[MOVING] = std[MOVING] + 0.01 + 0.1 * mean[MOVING]
            z_mag = float(max((value[i] - mean[i]) / spread[i] for i in (MAG, MOVING, PEAK)))
            z_dir = float(np.max(np.abs(value[VX:VY + 1] - mean[VX:VY + 1]) / spread[VX:VY + 1]))
            unexpected = max(z_mag, min(z_dir, z_mag + 3.0))  # direction counts once something moves
            where = {"box": list(boxes[name]), "size": list(self._size)} if name in boxes else {}
            traces.append({"name": f"unexpected_motion:{name}", "label": f"motion in region '{name}'",
                           "value": float(value[MAG]), "unit": "px/frame", "mean": float(mean[MAG]),
                           "spread": float(spread[MAG]), **where})
            candidates = [(unexpected, f"unexpected_motion:{name}",
                           (f"unexpected motion in region '{name}' during '{action}': "
                                        f"{value[MAG]:.2f} px/frame on average, {value[MOVING]:.0%} of it moving, "
                                        f"towards ({value[VX]:+.1f}, {value[VY]:+.1f}) at {progress:.0%} of the "
                                        f"action; nominal {mean[MAG]:.2f} +- {std[MAG]:.2f} px/frame, "
                                        f"{mean[MOVING]:.0%} moving"))]
            if mode in ("some", "both"):
                expected = mean[CUM]
                # the spread stays the nominal one at the action's end: an overrun adds no executions to widen it
                spread_c = std[CUM] + 0.15 * abs(expected) + 1e-3
                if progress > 1.0 and self.config["extrapolate_missing"]:
                    expected = learned.mean[-1, CUM] * progress  # running late: still owed at the nominal rate
                z_miss = float(self.config["missing_weight"]) * (expected - value[CUM]) / spread_c
                traces.append({"name": f"missing_motion:{name}", "label": f"motion accumulated in region '{name}'",
                               "value": float(value[CUM]), "unit": "px", "mean": float(expected),
                               "spread": float(spread_c), **where})
                candidates.append((z_miss, f"missing_motion:{name}",
                                   (f"missing motion in region '{name}' during '{action}': "
                                            f"{value[CUM]:.1f} px accumulated by {progress:.0%} of the action, "
                                            f"nominal {expected:.1f} +- {std[CUM]:.1f}")))
                missing.append((z_miss * (float(self.config["whole_image_weight"]) if roi is None else 1.0),
                                candidates[-1][2], candidates[-1][1]))
            if roi is None:  # the whole image backs up the task's own regions, which name the place better
                candidates = [(z * float(self.config["whole_image_weight"]), label, text)
                              for z, label, text in candidates]
            for z, label, sentence in candidates:
                per_region[name] = max(per_region.get(name, -np.inf), float(z))
                if best is None or z > best[0]:
                    best = (float(z), sentence, label)
        if best is None:
            return None
        cap = float(self.config["max_frame_deviation"])  # 10 sigma is certain; more would only stretch the tail
        self._recent.append(min(best[0], cap))
        if missing:
            z, sentence, label = max(missing)
            self._recent_missing.append((min(z, cap), sentence, label))
        value, evidence = float(np.mean(self._recent)), best[1]
        # the check that deviates most, named as failure-mode signatures can name it ("unexpected_motion:book")
        details = ScoreDetails(check=best[2], extras={"regions": per_region, "progress": progress,
                                                     "frame_deviation": best[0], "traces": traces})
        if self._carried is not None and self._carried[0] > value:
            value = self._carried[0]
            evidence = f"still unresolved from the previous action: {self._carried[1]}"
            details.extras["carried_missing"] = self._carried[0]
            details.check = self._carried[2]
        return Score(value=value, evidence=evidence, details=details)

    # -- persistence -----------------------------------------------------------------------
    def fit_is_reproducible(self) -> bool:
        """Frame statistics and their means and spreads: the same trials give the same statistics."""
        return True

    def fitted_state(self) -> dict[str, Any]:
        """The saved state and the training trials' frame statistics (out-of-fold calibration reads them)."""
        return {**super().fitted_state(), "records": [records for _, records in self._training]}

    def restore_fitted_state(self, state: Mapping[str, Any], trials: Sequence[Trial]) -> None:
        records = state["records"]
        if len(records) != len(trials):
            raise ValueError(f"frame statistics of {len(records)} trials, fitting on {len(trials)}")
        super().restore_fitted_state(state, trials)
        self._training = list(zip(trials, records))

    def extra_state(self) -> dict[str, Any]:
        return {"durations": {str(k): v for k, v in self.durations.items()},
                "stats": [{"action": a, "region": r, "mean": s.mean.tolist(), "std": s.std.tolist(),
                           "count": s.count.tolist()} for (a, r), s in self.stats.items()]}

    def load_extra_state(self, state: Mapping[str, Any]) -> None:
        self.durations = {int(k): float(v) for k, v in state.get("durations", {}).items()}
        self.stats = {(int(s["action"]), str(s["region"])): RegionStats(np.array(s["mean"]), np.array(s["std"]),
                                                                        np.array(s["count"]))
                      for s in state.get("stats", [])}
        bins = int(self.config["bins"])
        for i, ((action, region), stats) in enumerate(self.stats.items()):
            for key, value, shape in (("mean", stats.mean, (bins, len(STAT_NAMES))),
                                      ("std", stats.std, (bins, len(STAT_NAMES))), ("count", stats.count, (bins,))):
                if value.shape != shape:
                    raise ModelFileError(f"detector.json: state.stats[{i}].{key} (action {action}, region {region!r}) "
                                         f"has shape {value.shape}, expected {shape} from config.bins = {bins}; refit")


def _frame_size(context: FrameContext, size: tuple[int, int]) -> tuple[int, int]:
    """(width, height) of the camera frame the boxes are given in (the working size when it is absent)."""
    frame = context.observation.frame
    return (frame.shape[1], frame.shape[0]) if frame is not None else size


def _working_box(box: Sequence[float], context: FrameContext,
                 size: tuple[int, int]) -> tuple[int, int, int, int] | None:
    """A box in camera pixels at the working size, clipped; None when under 2 px on a side."""
    w, h = size
    fw, fh = _frame_size(context, size)
    sx, sy = w / fw, h / fh
    x0, y0, x1, y1 = box
    bx0, by0 = int(max(0, np.floor(x0 * sx))), int(max(0, np.floor(y0 * sy)))
    bx1, by1 = int(min(w, np.ceil(x1 * sx))), int(min(h, np.ceil(y1 * sy)))
    if bx1 - bx0 < 2 or by1 - by0 < 2:
        return None
    return bx0, by0, bx1, by1


def _objects_box(objects: Sequence[str], axis: str, margin: float, context: FrameContext,
                 size: tuple[int, int]) -> tuple[int, int, int, int] | None:
    """Union of the named objects' boxes this frame plus ``margin``, spread along ``axis`` (x: full height)."""
    boxes = [context.observation.object_boxes.get(o) for o in objects]
    boxes = [b for b in boxes if b is not None and np.all(np.isfinite(b))]
    if not boxes:
        return None
    arr = np.array(boxes, dtype=np.float64)
    x0, y0 = arr[:, 0].min() - margin, arr[:, 1].min() - margin
    x1, y1 = arr[:, 2].max() + margin, arr[:, 3].max() + margin
    fw, fh = _frame_size(context, size)
    if axis == "x":
        y0, y1 = 0, fh
    elif axis == "y":
        x0, x1 = 0, fw
    return _working_box((x0, y0, x1, y1), context, size)


def _progress_bin(durations: Mapping[int, float], bins: int, action_id: int | None,
                  elapsed: float) -> tuple[int, float] | None:
    """(progress bin, progress) of a frame: elapsed time over the action's nominal median duration."""
    duration = durations.get(int(action_id)) if action_id is not None else None
    if not duration:
        return None
    progress = elapsed / duration
    return min(bins - 1, max(0, int(progress * bins))), progress


def _nearest_filled(per_bin: list[list[np.ndarray]], b: int) -> int | None:
    filled = [i for i, v in enumerate(per_bin) if v]
    if not filled:
        return None
    return min(filled, key=lambda i: abs(i - b))


def _contexts(detector: Detector, trial: Trial, cache: FeatureCache):  # type: ignore[no-untyped-def]
    """Replay a trial as FrameContexts with a shared cache (the one frame loop, with the detector's reset)."""
    return replay_trial(detector.task, trial, cache=cache, expected_durations=detector.expected_durations,
                        with_frames=True, on_start=detector.reset)
