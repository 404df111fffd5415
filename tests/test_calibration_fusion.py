"""The fused calibration of several learned detectors: the union of their alarms meets the trial-level target on
new nominal trials (``calibrate_fusion(method="tail")``), where one common factor fitted to the same few trials
(``method="common"``) lets their false alarms add up. Synthetic trial maxima from known distributions, then
``taskmon fit`` on toy trials."""

from __future__ import annotations

import json
import logging
import types
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
import pytest
from toy_monitoring import WeightDetector, installed, toy_task, toy_trial

from taskmon.cli import main
from taskmon.detectors import discovery
from taskmon.detectors.config import DetectorConfig
from taskmon.detectors.contract import Detector, TrialScores, trial_calibration
from taskmon.detectors.frames import FrameContext
from taskmon.detectors.score import Calibration, Threshold, lognormal_tail
from taskmon.errors import ConfigError
from taskmon.monitor.offline import monitor_trial
from taskmon.pipeline.calibration import FusedScores, calibrate_fusion
from taskmon.pipeline.models import load_models
from taskmon.trial.trial import WRENCH


def synthetic(rng: np.random.Generator, n: int, rho: float, sigmas=(0.3, 0.5, 0.4)) -> np.ndarray:
    """n trials' maxima of len(sigmas) detectors: log-normal, log-correlation ``rho`` between every pair."""
    k = len(sigmas)
    cov = np.full((k, k), rho) + np.eye(k) * (1.0 - rho)
    return np.exp(0.5 + rng.multivariate_normal(np.zeros(k), cov, n) * np.asarray(sigmas))


def calibrated(task, maxima: np.ndarray, target: float) -> list[Detector]:
    """One detector per column, each trial-calibrated alone on its column (one frame per trial, window 0)."""
    detectors = []
    for j in range(maxima.shape[1]):
        d = WeightDetector(task, instance_name=f"d{j}")
        scored = [TrialScores(types.SimpleNamespace(name=f"t{i}"), [0.0], [0], [maxima[i, j]])
                  for i in range(len(maxima))]
        for i, s in enumerate(scored):
            s.trial_id = i
        d.calibration = trial_calibration(Calibration(Threshold(1.0, 1.0)), scored, target, False, 0.0, f"d{j}")
        d.calibration_scores = scored
        detectors.append(d)
    return detectors


def union_fpr(detectors: list[Detector], fresh: np.ndarray) -> float:
    """Share of fresh nominal trials on which any detector reaches its threshold."""
    normalised = [1.0 + (fresh[:, j] - d.calibration.default.threshold) / d.calibration.default.scale
                  for j, d in enumerate(detectors)]
    return float(np.mean(np.max(np.column_stack(normalised), axis=1) >= 1.0))


def mean_fused_fpr(method: str, n: int, target: float, rho: float, fits: int, seed: int) -> tuple[float, list[dict]]:
    task = toy_task(detectors=[{"type": "toy_weight", "name": f"d{j}"} for j in range(3)])
    rng = np.random.default_rng(seed)
    rates, summaries = [], []
    for _ in range(fits):
        detectors = calibrated(task, synthetic(rng, n, rho), target)
        scores = FusedScores([{d.instance_name: d.calibration_scores[i] for d in detectors} for i in range(n)])
        summaries.append(calibrate_fusion(task, detectors, [], target, 0.0, method=method, scores=scores))
        rates.append(union_fpr(detectors, synthetic(rng, 10000, rho)))
    return float(np.mean(rates)), summaries


@pytest.fixture(autouse=True)
def quiet(caplog):
    caplog.set_level(logging.ERROR)


@pytest.mark.parametrize("n,target,rho,fits", [(30, 0.05, 0.0, 40), (15, 0.01, 0.0, 40), (34, 0.05, 0.6, 20)])
def test_union_of_three_learned_detectors_meets_the_target_on_fresh_trials(n: int, target: float, rho: float,
                                                                           fits: int) -> None:
    # each detector alone sits at its own trial level (0 alarms allowed: its largest calibration maximum or its own
    # tail model's level at the target); one common factor, even read off a tail model of the union's maxima, lets
    # the detectors' false alarms add up on new trials (9.4 % and 8.4 % before the single-detector tail rule)
    common, _ = mean_fused_fpr("common", n, target, rho, fits=fits, seed=11)
    tail, summaries = mean_fused_fpr("tail", n, target, rho, fits=fits, seed=11)
    assert common > 1.2 * target and common > tail
    assert 0.3 * target <= tail <= 1.2 * target, (common, tail)
    s = summaries[0]
    assert s["method"] == "tail" and s["trials"] == n and s["alarmed"] == s["allowed_alarms"] == 0
    assert set(s["detectors"]) == {"d0", "d1", "d2"} and s["extrapolated"]
    assert all(d["trials"] == n and d["level"] > 0 for d in s["detectors"].values())
    assert ("fewer than 20" in s.get("warning", "")) == (n < 20)


def test_correlated_detectors_are_not_held_to_a_kth_of_the_target_each() -> None:
    task = toy_task(detectors=[{"type": "toy_weight", "name": f"d{j}"} for j in range(3)])
    rng = np.random.default_rng(5)
    independent = calibrated(task, synthetic(rng, 40, 0.0), 0.05)
    one = synthetic(rng, 40, 0.0)[:, :1]
    same = calibrated(task, np.hstack([one, one * 1.1, one * 0.9]), 0.05)  # three views of one signal

    def fuse(detectors):
        scores = FusedScores([{d.instance_name: d.calibration_scores[i] for d in detectors} for i in range(40)])
        return calibrate_fusion(task, detectors, [], 0.05, 0.0, scores=scores)

    apart, together = fuse(independent), fuse(same)
    assert apart["marginal_tail_p"] == pytest.approx(1 - 0.95 ** (1 / 3), rel=0.05)  # Sidak: independent
    assert together["marginal_tail_p"] > 0.04  # nearly the whole 5 % each: they alarm on the same trials
    assert min(min(row[:i] + row[i + 1:]) for i, row in enumerate(together["correlation"]["lower_95"])) > 0.9


def test_lognormal_tail_predictive_level_and_censoring() -> None:
    rng = np.random.default_rng(2)
    whole, upper = [], []
    for _ in range(400):  # the predictive level is exceeded at the asked rate on average over fits
        maxima, fresh = np.exp(rng.normal(0.2, 0.4, 15)), np.exp(rng.normal(0.2, 0.4, 4000))
        whole.append(np.mean(fresh > lognormal_tail(maxima, share=1.0).level(0.01)))
        upper.append(np.mean(fresh > lognormal_tail(maxima).level(0.01)))  # the largest two thirds: a bit wider
    assert np.mean(whole) == pytest.approx(0.01, abs=0.0015)
    assert 0.006 <= np.mean(upper) <= 0.01
    # a few tiny maxima (quiet trials) do not widen the tail the threshold is read from
    tiny = np.r_[np.exp(rng.normal(0.0, 0.3, 20)), [0.01, 0.02]]
    assert lognormal_tail(tiny).level(0.01) < 0.6 * lognormal_tail(tiny, share=1.0).level(0.01)
    values = np.exp(rng.normal(0.0, 0.5, 60))
    low = np.sort(values)[:10]
    censored = values.copy()
    censored[np.isin(values, low)] = -np.inf  # the ten lowest quiet for the whole window
    fit, full = lognormal_tail(censored, share=1.0), lognormal_tail(values, share=1.0)
    assert fit.censored == 10 and fit.trials == 60 and fit.fitted == 50
    assert fit.mu == pytest.approx(full.mu, abs=0.1) and fit.sigma == pytest.approx(full.sigma, rel=0.2)
    assert lognormal_tail(np.array([0.5, 0.7, -1.0, np.nan])) is None  # two positive maxima: no tail


def test_fixed_detectors_use_up_the_target_first_and_an_unknown_method_is_refused() -> None:
    task = toy_task(detectors=[{"type": "toy_weight", "name": f"d{j}"} for j in range(2)])
    rng = np.random.default_rng(9)
    detectors = calibrated(task, synthetic(rng, 40, 0.0, sigmas=(0.3, 0.4)), 0.05)
    rule = WeightDetector(task, instance_name="rule")  # fixed threshold: alarms on 1 of the 40 trials
    rule.calibration = Calibration(Threshold(1.0, 1.0))
    flags = [TrialScores(types.SimpleNamespace(name=f"t{i}"), [0.0], [0], [2.0 if i == 7 else 0.0]) for i in range(40)]
    rows = [{"rule": flags[i], **{d.instance_name: d.calibration_scores[i] for d in detectors}} for i in range(40)]
    summary = calibrate_fusion(task, [rule, *detectors], [], 0.05, 0.0, scores=FusedScores(rows))
    assert summary["fixed_alarmed"] == 1 and summary["fixed"] == ["rule"]
    assert summary["learned_budget"] == pytest.approx(0.05 - 1 / 40)
    assert summary["alarmed"] == 1  # the rule's own; the learned detectors keep the other 39 quiet
    with pytest.raises(ConfigError, match="method must be one of tail, common"):
        calibrate_fusion(task, detectors, [], 0.05, 0.0, method="median", scores=FusedScores(rows))


# -- through taskmon fit ----------------------------------------------------------------------------------------
class AxisConfig(DetectorConfig):
    axis: int = 0


class AxisDetector(Detector):
    """|wrench[axis] - its nominal mean| in nominal standard deviations (each axis has its own noise)."""

    name: ClassVar[str] = "toy_axis"
    version: ClassVar[str] = "1"
    modalities: ClassVar[tuple[str, ...]] = ("wrench",)
    per_action_thresholds: ClassVar[bool] = False
    config_model: ClassVar[type[DetectorConfig]] = AxisConfig

    def __init__(self, task, config: Mapping[str, Any] | None = None, instance_name: str | None = None) -> None:
        super().__init__(task, config, instance_name)
        self.stats = np.array([0.0, 1.0])

    def fit(self, trials, progress=None) -> None:  # type: ignore[no-untyped-def]
        values = np.concatenate([t.per_frame(WRENCH)[:, self.config.axis] for t in trials])
        self.stats = np.array([float(values.mean()), max(float(values.std()), 1e-3)])
        self.fitted = True

    def score_frame(self, context: FrameContext) -> float | None:
        if context.observation.wrench is None:
            return None
        return abs(float(context.observation.wrench[self.config.axis]) - self.stats[0]) / self.stats[1]

    def state_tensors(self) -> dict[str, np.ndarray]:
        return {"stats": self.stats}

    def load_state_tensors(self, tensors: Mapping[str, np.ndarray]) -> None:
        self.stats = np.asarray(tensors["stats"])


def test_cli_fit_of_several_learned_detectors_records_the_union_and_keeps_held_out_trials_quiet(
        tmp_path, monkeypatch, capsys) -> None:
    from taskmon.trial.native import write_trial as save_trial

    monkeypatch.setattr(discovery, "installed_detectors", lambda: installed(WeightDetector, AxisDetector))
    task = toy_task(detectors=[{"type": "toy_weight", "name": "weight"},
                               *({"type": "toy_axis", "name": f"axis{a}", "config": {"axis": a}} for a in (0, 1, 3))])
    folder = tmp_path / "trials"
    for trial in [toy_trial(f"n{s}", seed=s) for s in range(30)]:
        save_trial(trial, folder / trial.name)
    task_file = tmp_path / "task.yaml"
    task_file.write_text(json.dumps(task.model_dump(mode="json", exclude_none=True)))
    assert main(["fit", "--task", str(task_file), "--trials", str(folder), "--out", str(tmp_path / "m"),
                 "--quiet", "--target-trial-fpr", "0.05"]) == 0
    out = capsys.readouterr().out
    assert "fused alarm (tail): 4 learned detectors" in out
    fusion = json.loads((tmp_path / "m" / "models.json").read_text())["fit"]["fusion"]
    assert fusion["method"] == "tail" and fusion["trials"] == 30 and fusion["extrapolated"]
    assert sorted(fusion["levels"]) == ["axis0", "axis1", "axis3", "weight"]
    assert 0.05 / 4 * 0.9 < fusion["marginal_tail_p"] < 0.05
    models = load_models(tmp_path / "m", task)
    saved = {d.instance_name: d.calibration.fused_level for d in models.detectors}
    assert saved == pytest.approx(fusion["levels"])  # the thresholds monitor reads are the union's
    held_out = [toy_trial(f"h{s}", seed=s) for s in range(5000, 5060)]
    flagged = sum(monitor_trial(task, models.detectors, t).verdict != "nominal" for t in held_out)
    assert flagged <= 6  # target 5 % of 60: 3; the four detectors' own thresholds alone flag far more
    assert monitor_trial(task, models.detectors, toy_trial("drop", seed=7, drop_at=45)).verdict == "drop"


def test_one_learned_detector_with_rules_is_calibrated_as_before() -> None:
    # the bundled defaults (expectations + motion_expectation): one adjustable detector, so the tail method leaves
    # the measured common factor in charge and the thresholds are those of the common method, bit for bit
    task = toy_task(detectors=[{"type": "toy_weight", "name": "d0"}])
    rng = np.random.default_rng(4)
    maxima = synthetic(rng, 34, 0.0, sigmas=(0.4,))
    results = {}
    for method in ("common", "tail"):
        (learned,) = calibrated(task, maxima, 0.05)
        rule = WeightDetector(task, instance_name="rule")
        rule.calibration = Calibration(Threshold(1.0, 1.0))
        flags = [TrialScores(types.SimpleNamespace(name=f"t{i}"), [0.0], [0], [0.0]) for i in range(34)]
        rows = [{"rule": flags[i], "d0": learned.calibration_scores[i]} for i in range(34)]
        summary = calibrate_fusion(task, [rule, learned], [], 0.05, 0.0, method=method, scores=FusedScores(rows))
        results[method] = (summary, learned.calibration.to_json())
    assert results["tail"] == results["common"] and results["tail"][0]["method"] == "common"
