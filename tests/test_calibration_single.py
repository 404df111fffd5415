"""One learned detector's own trial-level threshold from few calibration trials: the order statistic of a few tens of
trial maxima scatters as much as the rate it aims at, so with fewer than EMPIRICAL_ALARMS allowed alarms the level
is the higher of it and a tail model's predictive level (``resolve_trial_level``); with enough trials nothing
changes. Synthetic trial maxima from known distributions, then ``taskmon fit`` on toy trials."""

from __future__ import annotations

import json
import logging
import types

import numpy as np
import pytest
from toy_monitoring import WeightDetector, fit_toy_on_cli, installed, toy_trial

from taskmon.detectors import discovery
from taskmon.detectors.contract import TrialScores, resolve_trial_level, trial_calibration
from taskmon.detectors.score import EMPIRICAL_ALARMS, Calibration, Threshold, allowed_alarms, trial_level


def calibrate_on(maxima: np.ndarray, target: float) -> Calibration:
    """A detector's trial calibration on these trial maxima (one frame per trial, no window)."""
    scored = [TrialScores(types.SimpleNamespace(name=f"t{i}"), [0.0], [0], [float(m)]) for i, m in enumerate(maxima)]
    return trial_calibration(Calibration(Threshold(1.0, 1.0)), scored, target, False, 0.0, "d")


def fresh_rate(calibration: Calibration, level: float, fresh: np.ndarray) -> float:
    """Share of fresh nominal maxima at or above the level (on the frame scale the maxima were given on)."""
    return float(np.mean(fresh >= level))


@pytest.fixture(autouse=True)
def quiet(caplog):
    caplog.set_level(logging.ERROR)


@pytest.mark.parametrize("draw", ["lognormal", "gumbel"])
@pytest.mark.parametrize("target", [0.05, 0.01])
def test_order_statistic_of_22_trials_overshoots_and_the_tail_rule_holds_it(draw: str, target: float) -> None:
    rng = np.random.default_rng(7)

    def sample(size: int) -> np.ndarray:
        if draw == "lognormal":
            return np.exp(rng.normal(0.0, 0.5, size))
        return 2.0 + 0.3 * rng.gumbel(size=size)

    n = 22
    assert allowed_alarms(target, n) == (0, target == 0.05)  # 0 alarms allowed; 1 % is not even resolved
    order_rates, tail_rates = [], []
    for _ in range(150):
        calibration = calibrate_on(sample(n), target)
        info = calibration.trial
        assert info is not None and info.order_level is not None and info.tail is not None
        assert info.level >= info.order_level and info.alarmed == 0  # never below the order statistic
        assert info.method == ("tail" if info.level > info.order_level else "order")
        assert info.extrapolated == (target == 0.01) and info.tail["tail_p"] == target and info.tail["trials"] == n
        fresh = sample(20_000)
        order_rates.append(fresh_rate(calibration, info.order_level, fresh))
        tail_rates.append(fresh_rate(calibration, info.level, fresh))
    order_rates, tail_rates = np.array(order_rates), np.array(tail_rates)
    assert np.all(tail_rates <= order_rates)  # the higher of the two levels: every fit's rate can only fall
    if target == 0.05:
        # the largest of 22 maxima meets 1 / 23 = 4.3 % on average, but one fit in three overshoots the target and
        # about one in twelve doubles it; the tail rule holds the average and cuts the doubled fits
        assert order_rates.mean() == pytest.approx(1 / 23, abs=0.01)
        assert np.mean(order_rates > target) > 0.25 and np.mean(order_rates > 2 * target) > 0.06
        assert tail_rates.mean() < 0.8 * target
        assert np.mean(tail_rates > 2 * target) < 0.75 * np.mean(order_rates > 2 * target)
    else:
        # 1 % with 22 trials: the largest maximum (and the normal fit above it) is exceeded 3-4 times too often
        assert order_rates.mean() > 3 * target
        assert 0.5 * target < tail_rates.mean() < 1.2 * target
        worst = np.argmax(order_rates)  # the fit whose 22 trials missed the tail most
        assert order_rates[worst] > 10 * target and tail_rates[worst] < order_rates[worst] / 2
    # what it cannot do: 22 trials that all missed the tail give a narrow fit too (at 5 % the worst fit's rate
    # falls by a fifth or so, not to the target)


def test_with_enough_trials_the_order_statistic_alone_sets_the_level() -> None:
    rng = np.random.default_rng(3)
    maxima = np.exp(rng.normal(0.0, 0.5, 150))  # 5 % of 151: 6 allowed alarms, at least EMPIRICAL_ALARMS
    allowed, resolved = allowed_alarms(0.05, 150)
    assert allowed >= EMPIRICAL_ALARMS and resolved
    info = calibrate_on(maxima, 0.05).trial
    assert info is not None and info.method == "order" and info.tail is None and info.order_level is None
    assert info.level == trial_level(maxima, 0.05)[0] and info.alarmed == allowed  # exactly as before
    assert info.warning is None and not info.extrapolated


def test_unresolved_target_is_extrapolated_by_the_tail_and_said() -> None:
    rng = np.random.default_rng(5)
    maxima = np.exp(rng.normal(0.0, 0.5, 22))
    info = resolve_trial_level(maxima, 0.01, 0.0, "d")  # 1 % with 22 trials: not resolved (99 needed)
    assert not info.resolved and info.extrapolated and info.method == "tail" and info.level > maxima.max()
    assert "cannot be resolved with 22 nominal calibration trials (99 or more are needed)" in info.warning
    assert "extrapolates a" in info.warning and "tail of their maxima to tail probability 0.01" in info.warning
    few = np.array([0.5, 0.7, -1.0, np.nan, -np.inf])  # two positive maxima: no tail model, the order statistic
    assert resolve_trial_level(few, 0.05, 0.0, "d").tail is None


def test_cli_fit_records_the_tail_model_in_models_json(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setattr(discovery, "installed_detectors", lambda: installed(WeightDetector))
    trials = [toy_trial(f"n{s}", seed=s) for s in range(22)]
    assert fit_toy_on_cli(trials, tmp_path, "--target-trial-fpr", "0.01") == 0
    out = capsys.readouterr().out
    saved = json.loads((tmp_path / "m" / "models.json").read_text())
    info = saved["fit"]["detectors"]["weight"]["calibration"]
    assert info["mode"] == "trial" and info["trials"] == 22 and info["extrapolated"]
    assert info["tail"]["trials"] == 22 and info["tail"]["tail_p"] == 0.01 and info["tail"]["tail"] in (
        "log-normal", "gumbel")
    assert info["method"] == "tail" and info["threshold"] > 0 and info["level"] > info["order_level"]
    assert "tail model" in out
    detector = json.loads((tmp_path / "m" / "detectors" / "weight" / "detector.json").read_text())
    assert detector["calibration"]["trial"]["method"] == "tail"
