"""Trial-level calibration: windowed trial maxima, the trial target, out-of-fold scores, fused calibration,
a learned persistence window and learned expectation bounds, on toy trials whose answer is known."""

from __future__ import annotations

import json

import numpy as np
import pytest
from toy_monitoring import WeightDetector, fit_toy_on_cli, installed, toy_task, toy_trial

from taskmon.cli import main
from taskmon.detectors import discovery
from taskmon.detectors.contract import Detector
from taskmon.detectors.score import Calibration, Threshold, trial_level, windowed_max
from taskmon.monitor.fusion import FusionConfig, Persistence
from taskmon.monitor.offline import monitor_trial
from taskmon.pipeline.calibration import calibrate_fusion, longest_run
from taskmon.pipeline.fit import fit_task
from taskmon.pipeline.models import load_models
from taskmon.task.model import TaskModel
from taskmon.trial.trial import WRENCH


@pytest.fixture
def toy_installed(monkeypatch):
    monkeypatch.setattr(discovery, "installed_detectors", lambda: installed(WeightDetector))


def nominal(first: int, n: int) -> list:
    return [toy_trial(f"n{s}", seed=s) for s in range(first, first + n)]


def trial_alarms(detector: Detector, trials, window_s: float = 0.0) -> int:
    """How many trials the monitor would flag with this detector alone (persistence ``window_s``)."""
    flagged = 0
    for trial in trials:
        s = detector.trial_scores(trial)
        norm = s.normalised(detector.calibration, detector.per_action_thresholds)
        flagged += windowed_max(s.times, norm, s.action_ids, window_s) >= 1.0
    return flagged


# -- the windowed trial maximum is what the monitor's persistence confirms -----------------------------------
@pytest.mark.parametrize("window", [0.0, 0.15, 0.4])
def test_windowed_maximum_agrees_with_persistence(window: float) -> None:
    rng = np.random.default_rng(3)
    for _ in range(40):
        times = np.cumsum(rng.uniform(0.05, 0.15, 60))
        values = rng.normal(0.5, 0.5, 60)
        values[rng.random(60) < 0.1] = np.nan
        segments = np.repeat([0, 1, 2], 20)
        level = windowed_max(times, values, segments, window)
        for c in (level - 1e-9, level + 1e-9):
            confirmed = False
            for seg in (0, 1, 2):  # one persistence per action, as the monitor keeps
                run = Persistence(window)
                for t, v in zip(times[segments == seg], values[segments == seg]):
                    run.update(float(t), 0, float(v) / c if c > 0 else float(v))
                confirmed |= run.confirmed
            assert confirmed == (c <= level), (window, level, c)


def test_trial_level_allows_the_target_share_and_warns_when_unresolved() -> None:
    maxima = np.linspace(0.0, 10.0, 200)
    level, allowed, resolved = trial_level(maxima, 0.01)
    assert (allowed, resolved) == (1, True) and int(np.sum(maxima >= level)) == 1  # (1 + 1) / 201 <= 1 %
    few = np.array([1.0, 1.2, 0.9, 1.1, 1.05])
    level, allowed, resolved = trial_level(few, 0.01)
    assert (allowed, resolved) == (0, False)
    assert level > few.max() and level >= few.mean() + 2.3 * few.std(ddof=1)  # the normal fit extrapolates


def test_scaled_threshold_divides_the_normalised_score() -> None:
    t = Threshold(threshold=3.0, scale=2.0)
    for value in (-1.0, 1.0, 3.0, 7.5):
        assert t.scaled(1.7).normalise(value) == pytest.approx(t.normalise(value) / 1.7)
    calibration = Calibration(t, per_action={1: Threshold(5.0, 1.0)}, mode="trial")
    round_trip = Calibration.from_json(json.loads(json.dumps(calibration.scaled(2.0).to_json())))
    assert round_trip.for_action(1).normalise(9.0) == pytest.approx(Threshold(5.0, 1.0).normalise(9.0) / 2.0)
    assert Calibration.from_json({"default": {"threshold": 1.0, "scale": 1.0}}).mode == "frame"  # older files


# -- a detector calibrated to a trial-level target --------------------------------------------------------------
def test_trial_mode_meets_the_target_on_held_out_nominal_trials_where_frame_mode_does_not() -> None:
    task = toy_task()
    train, held_out = nominal(0, 30), nominal(1000, 300)
    frame = WeightDetector(task)
    frame.fit(train)
    frame.calibrate(nominal(100, 100), target_fpr=0.01)
    trial = WeightDetector(task)
    trial.fit(train)
    calibration = trial.calibrate(nominal(100, 100), target_fpr=0.01, target_trial_fpr=0.05, training_trials=train)
    assert calibration.mode == "trial" and calibration.trial is not None
    info = calibration.trial
    assert info.trials == 130 and info.out_of_fold == 30 and info.resolved and info.warning is None
    assert info.alarmed <= info.allowed_alarms == 5  # (5 + 1) / 131 <= 5 %: a new trial alarms 5 % of the time
    frame_fpr = trial_alarms(frame, held_out) / len(held_out)
    trial_fpr = trial_alarms(trial, held_out) / len(held_out)
    assert frame_fpr > 0.3  # 1 % of 80 frames per trial: most trials alarm somewhere
    assert trial_fpr <= 0.10  # target 5 %, binomial noise on 300 held-out trials
    drops = [toy_trial(f"d{s}", seed=2000 + s, drop_at=45) for s in range(20)]
    assert trial_alarms(trial, drops) == 20  # the weight vanishing is still seen


def test_too_few_trials_for_the_target_is_said() -> None:
    detector = WeightDetector(toy_task())
    detector.fit(nominal(0, 10))
    calibration = detector.calibrate(nominal(100, 15), target_trial_fpr=0.01)
    info = calibration.trial
    assert info is not None and not info.resolved and info.trials == 15
    assert "cannot be resolved with 15 nominal calibration trials (99 or more are needed)" in info.warning
    assert info.fpr_upper_95 == pytest.approx(1 - 0.05 ** (1 / 15), abs=1e-3)


def test_out_of_fold_scores_come_from_copies_fitted_without_the_trial() -> None:
    train = nominal(0, 10)
    train[3] = toy_trial("odd", seed=3, drop_at=30)  # unlike the others: in sample it pulls the statistics
    detector = WeightDetector(toy_task())
    detector.fit(train)
    oof = {s.name: s for s in detector.out_of_fold_scores(train, folds=5)}
    in_sample = detector.trial_scores(train[3])
    assert set(oof) == {t.name for t in train} and all(s.out_of_fold for s in oof.values())
    assert np.nanmax(oof["odd"].values) > np.nanmax(in_sample.values)  # the copy never saw the odd trial
    assert detector.out_of_fold_scores(train[:9], folds=5) is None  # fewer than two trials per fold


# -- several detectors: the fused alarm meets the target ---------------------------------------------------------
class SideForceDetector(WeightDetector):
    """|fx - its nominal mean| in nominal standard deviations: noise independent of the weight detector's fz."""

    name = "toy_side_force"

    def fit(self, trials, progress=None) -> None:  # type: ignore[no-untyped-def]
        fx = np.concatenate([t.per_frame(WRENCH)[:, 0] for t in trials])
        self.mean[:], self.std[:] = float(fx.mean()), float(fx.std())
        self.fitted = True

    def score_frame(self, context):  # type: ignore[no-untyped-def]
        return abs(float(context.observation.wrench[0]) - self.mean[0]) / self.std[0]


def test_fused_calibration_keeps_the_fused_alarm_within_the_target() -> None:
    task = toy_task(detectors=[{"type": "toy_weight", "name": "a"}, {"type": "toy_side_force", "name": "b"}])
    train, calibration, held_out = nominal(0, 20), nominal(100, 150), nominal(1000, 300)
    detectors = [WeightDetector(task, instance_name="a"), SideForceDetector(task, instance_name="b")]
    for d in detectors:
        d.fit(train)
        d.calibrate(calibration, target_trial_fpr=0.05)

    def fused_fpr(trials) -> float:
        flagged = 0
        for trial in trials:
            per = [d.trial_scores(trial) for d in detectors]
            norm = np.fmax(*[s.normalised(d.calibration, False) for s, d in zip(per, detectors)])
            flagged += windowed_max(per[0].times, norm, per[0].action_ids) >= 1.0
        return flagged / len(trials)

    separately = fused_fpr(held_out)
    summary = calibrate_fusion(task, detectors, calibration, 0.05, 0.0)
    assert summary["trials"] == 150 and summary["alarmed"] <= summary["allowed_alarms"] == 6
    assert summary["level"] > 1.0 and all(d.calibration.fused_level == summary["level"] for d in detectors)
    together = fused_fpr(held_out)
    assert separately > 0.07  # two independent detectors at 5 % each: nearly 10 % fused
    assert together <= 0.07 and together < separately


def test_fused_calibration_warns_when_every_detector_rests_on_its_largest_calibration_maximum() -> None:
    task = toy_task(detectors=[{"type": "toy_weight", "name": "a"}, {"type": "toy_side_force", "name": "b"}])
    train, calibration = nominal(0, 20), nominal(100, 20)  # 5 % on 20 trials: resolved, but 0 alarms allowed
    detectors = [WeightDetector(task, instance_name="a"), SideForceDetector(task, instance_name="b")]
    for d in detectors:
        d.fit(train)
        d.calibrate(calibration, target_trial_fpr=0.05)
        assert d.calibration.trial.resolved and d.calibration.trial.allowed_alarms == 0
    own = {d.instance_name: d.calibration.default.threshold for d in detectors}
    summary = calibrate_fusion(task, detectors, calibration, 0.05, 0.0, method="common")
    # the common factor no longer rests on the order statistic of 20 fused maxima alone (0 alarms allowed: each
    # detector just above its own largest, the union quiet by construction): a tail model of the fused maxima is
    # asked too, and the common level is the higher of the two, so the union is held, not left to add up
    assert summary["allowed_alarms"] == 0 and summary["tail"] is not None and summary["tail"]["trials"] == 20
    assert summary["level"] >= summary["order_level"] and summary["alarmed"] == 0
    assert "cannot show how their false alarms add up" not in summary.get("warning", "")
    assert all(d.calibration.default.threshold >= own[d.instance_name] - 1e-9 for d in detectors) or \
        summary["level_method"] == "order"
    for d in detectors:  # the default (tail) method moves each above its own largest maximum: the union's share
        d.calibrate(calibration, target_trial_fpr=0.05)
    tail = calibrate_fusion(task, detectors, calibration, 0.05, 0.0)
    assert tail["method"] == "tail" and "cannot show" not in tail.get("warning", "")
    levels = tail["levels"].values()  # none below its own largest maximum (the floor), some above it
    assert min(levels) >= 1.0 - 1e-5 and max(levels) > 1.0 and tail["alarmed"] == 0
    many = nominal(100, 150)  # 6 alarms allowed: the fused level is measured (common factor), no such warning
    for d in detectors:
        d.calibrate(many, target_trial_fpr=0.05)
    measured = calibrate_fusion(task, detectors, many, 0.05, 0.0)
    assert measured["method"] == "common" and "warning" not in measured


# -- through taskmon fit: the YAML and --target-trial-fpr, a learned persistence window ---------------------------
def test_fit_learns_the_persistence_window_from_nominal_alarm_durations(tmp_path, toy_installed) -> None:
    task = toy_task(fusion={"strategy": "max", "min_duration_s": "learn"})
    folder = tmp_path / "trials"
    from taskmon.trial.native import write_trial as save_trial

    for trial in nominal(0, 40):
        save_trial(trial, folder / trial.name)
    result = fit_task(task, folder, tmp_path / "models", progress=False)
    learned = result.statistics["fusion"]["min_duration_s"]
    assert learned["trials"] == 40
    assert learned["min_duration_s"] >= DT_FRAME  # frame mode flickers on nominal trials: a window is needed
    models = load_models(tmp_path / "models", task)
    config = FusionConfig.from_task(task, models.detectors)
    assert config.min_duration_s == learned["min_duration_s"]
    flagged = sum(monitor_trial(task, models.detectors, t).verdict != "nominal" for t in nominal(500, 40))
    assert flagged <= 4  # at most the target's share (1 %) of 40 plus noise; without the window most would flag
    drop = monitor_trial(task, models.detectors, toy_trial("drop", seed=7, drop_at=45))
    assert drop.verdict == "drop"


DT_FRAME = 0.1


def test_cli_target_trial_fpr(tmp_path, toy_installed, capsys) -> None:
    assert fit_toy_on_cli(nominal(0, 30), tmp_path, "--target-trial-fpr", "0.05") == 0
    out = capsys.readouterr().out
    assert "trial threshold" in out and "on 30 nominal trials, 30 out of fold: 0 alarm (target 0.05" in out
    saved = json.loads((tmp_path / "m" / "models.json").read_text())
    assert saved["fit"]["target_trial_fpr"] == 0.05
    assert saved["fit"]["detectors"]["weight"]["calibration"]["mode"] == "trial"
    detector = json.loads((tmp_path / "m" / "detectors" / "weight" / "detector.json").read_text())
    assert detector["calibration"]["trial"]["trials"] == 30
    assert main(["fit", "--task", str(tmp_path / "task.yaml"), "--trials", str(tmp_path / "trials"), "--out",
                 str(tmp_path / "m2"),
                 "--quiet", "--target-trial-fpr", "1.5"]) != 0
    assert "--target-trial-fpr must be in [0, 1), got 1.5" in capsys.readouterr().err


def test_yaml_settings_are_checked() -> None:
    base = toy_task().model_dump(mode="json", exclude_none=True)
    for fusion, ok in (({"min_duration_s": "learn"}, True), ({"min_duration_s": -1}, False),
                       ({"min_duration_s": "sometimes"}, False), ({"target_trial_fpr": 0.01}, True),
                       ({"target_trial_fpr": 1.0}, False)):
        data = {**base, "fusion": fusion}
        if ok:
            TaskModel.model_validate(data)
        else:
            with pytest.raises(Exception):  # noqa: B017 - pydantic's error; load_task turns it into a line
                TaskModel.model_validate(data)


def test_longest_run_stays_inside_one_action() -> None:
    times = np.arange(10) * 0.1
    values = np.array([0, 1, 1, 1, 0, 1, 1, 1, 1, 0], dtype=float)
    assert longest_run(times, values, np.zeros(10)) == pytest.approx(0.3, abs=1e-5)
    assert longest_run(times, values, np.array([0] * 7 + [1] * 3)) == pytest.approx(0.2, abs=1e-5)


# -- expectation bounds learned from nominal trials ---------------------------------------------------------------
def test_expectation_bound_learned_from_nominal_trials_and_margins_reported(tmp_path) -> None:
    from taskmon_plugins.expectations import ExpectationDetector

    actions = toy_task().model_dump(mode="json", exclude_none=True)["actions"]
    actions[2]["expectations"] = [{"name": "weight_felt", "signal": "wrench.fz", "below": "learn", "above": -12.0},
                                  {"name": "not_crushed", "signal": "wrench.fz", "tare": True, "below": 5.0}]
    task = toy_task(actions=actions, detectors=[{"type": "expectations"}])
    detector = ExpectationDetector(task)
    assert not detector.fitted  # a bound to learn: it must be fitted first
    detector.fit(nominal(0, 20))
    rows = {(r["expectation"], r["side"]): r for r in detector.fit_summary()["bounds"]}
    learned = rows[("weight_felt", "below")]
    assert learned["learned"] and learned["trials"] == 20
    # fz while carrying is -10 N with 0.2 N noise: the bound lies above the nominal maximum, by the spread floor
    assert -10.0 < learned["nominal_extreme"] < learned["bound"] < -8.5
    assert learned["nominal_margin"] == pytest.approx(learned["bound"] - learned["nominal_extreme"], abs=1e-5)
    written = rows[("weight_felt", "above")]
    assert not written["learned"] and written["bound"] == -12.0 and 1.0 < written["nominal_margin"] < 2.0
    assert rows[("not_crushed", "below")]["nominal_margin"] > 10.0  # tared: fz - fz(start), about -10 N

    def violated(trial) -> set[str]:
        detector.reset()
        names: set[str] = set()
        from taskmon.detectors.frames import replay_trial

        for context in replay_trial(task, trial, with_frames=False, on_start=detector.reset):
            names.update(detector.score_frame(context).details.violations)
        return names

    assert all("weight_felt" not in violated(t) for t in nominal(300, 20))
    assert "weight_felt" in violated(toy_trial("drop", seed=5, drop_at=45))
    # saved and loaded with its learned bound
    detector.save(tmp_path / "e")
    loaded = ExpectationDetector.load(tmp_path / "e", task)
    assert loaded.learned_bounds == detector.learned_bounds and loaded.fit_summary() == detector.fit_summary()
