"""Learned force bounds (``bound: learn``) on the real BIRL Baxter bags, leave-one-recording-day-out.

Skipped without the fixtures (``../shared/fixtures/real/birl_baxter_pick_place``) or ``rosbags``.
Day 2 has eight nominal bags, day 1 one nominal bag (S02, its force sensor reads +17 N more on z)
and the collision bag A02. The answers are the recordings' labels.

- Fitted on day 2, the learned bounds let day 1's nominal bag through, and the bundled detectors
  (learned expectations, hmm, predicate_chain) flag the collision and not S02.
- Fitted on day 1's single nominal bag, there is no spread across executions to measure: every
  learned bound sits the stated prior (a quarter of its signal's nominal range over the whole
  trial) beyond S02, the fit warns for each, and no day-2 nominal bag is flagged by them.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

from taskmon.detectors.discovery import build_detectors
from taskmon.monitor.offline import monitor_trial
from taskmon.task import load_task
from taskmon.tracking.durations import expected_durations
from taskmon.trial.trial import Trial

pytestmark = [pytest.mark.real, pytest.mark.slow]

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from calibration_birl import learned_task  # noqa: E402
from taskmon_plugins.expectations.learning import FEW_TRIALS_RANGE_SHARE, MIN_TRIALS  # noqa: E402


@pytest.fixture(scope="module")
def birl(birl_trials: dict) -> dict[str, list[Trial]]:
    """The bags of tests/conftest.py's birl_trials, as lists: day-2 nominal, day-1 nominal, the collision."""
    return {"day2": birl_trials["day2"], "day1": [birl_trials["S02"]], "collision": [birl_trials["A02"]]}


def _fitted(task, trials):  # type: ignore[no-untyped-def]
    detectors = build_detectors(task)
    durations = expected_durations(task, trials)
    for d in detectors:
        d.expected_durations = dict(durations)
        d.fit(trials)
        d.calibrate(trials, 0.01)
    return detectors, durations


def _violated(task, detectors, durations, trial) -> tuple[bool, set[str]]:  # type: ignore[no-untyped-def]
    report = monitor_trial(task, detectors, trial, expected_durations=durations)
    text = " ".join(a.explanation for a in report.actions if a.verdict != "nominal")
    return report.verdict != "nominal", set(re.findall(r"expectation '([^']+)'", text))


def test_force_bounds_learned_on_day_one_single_bag_fall_back_to_the_range_prior(birl, caplog) -> None:
    task = learned_task(load_task("birl_pick_place"), margin=1.0)
    assert len(birl["day1"]) < MIN_TRIALS
    with caplog.at_level("WARNING"):
        detectors, durations = _fitted(task, birl["day1"])
    (expectations,) = detectors
    rows = [r for r in expectations.fit_summary()["bounds"] if r["learned"]]
    assert len(rows) == 6  # every force / wrench bound of the task
    for row in rows:
        # one trial: no measured spread; the prior is a quarter of the signal's nominal range over the trial
        assert row["trials"] == 1 and "too few to measure" in row["warning"]
        assert row["spread"] == pytest.approx(FEW_TRIALS_RANGE_SHARE * row["nominal_range"], rel=1e-4)
        assert row["nominal_range"] > 5.0  # N: the carried object's weight is in it
        assert row["nominal_margin"] == pytest.approx(row["spread"], abs=1e-4)
    assert sum("too few to measure" in r.getMessage() for r in caplog.records) == 6
    for trial in birl["day2"]:
        flagged, violated = _violated(task, detectors, durations, trial)
        assert not violated, f"{trial.name}: {sorted(violated)}"
        assert not flagged, trial.name


def test_force_bounds_learned_on_day_two_let_day_one_through_and_the_monitor_flags_the_collision(birl) -> None:
    task = learned_task(load_task("birl_pick_place"), margin=1.0, all_detectors=True)
    detectors, durations = _fitted(task, birl["day2"])
    expectations = next(d for d in detectors if d.name == "expectations")
    rows = [r for r in expectations.fit_summary()["bounds"] if r["learned"]]
    assert len(rows) == 6 and not any(r.get("warning") for r in rows)  # eight trials: measured spreads
    assert all(0.0 < r["nominal_margin"] < 2.0 for r in rows)  # N beyond the day-2 extremes, not the prior's 4
    flagged, violated = _violated(task, detectors, durations, birl["day1"][0])
    assert not flagged and not violated
    flagged, _ = _violated(task, detectors, durations, birl["collision"][0])
    assert flagged
