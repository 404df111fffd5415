"""The public facade: what a user types after ``import taskmon`` works end to end."""

from __future__ import annotations

import taskmon
from taskmon.simulator import simulate_trial


def test_the_facade_monitors_a_simulated_failure() -> None:
    task = taskmon.load_task("bookshelf_place")
    trial = simulate_trial(task, rng=3, failure="book_dropped", video=False)
    detectors = taskmon.build_detectors(task, only=["expectations"])
    report = taskmon.monitor_trial(task, detectors, trial)
    assert isinstance(report, taskmon.Report)
    assert report.verdict == "book_dropped" and report.verdict != taskmon.Verdict.NOMINAL
    nominal = taskmon.monitor_trial(task, detectors, simulate_trial(task, rng=3, failure=None, video=False))
    assert nominal.verdict == taskmon.Verdict.NOMINAL


def test_every_exported_name_exists() -> None:
    missing = [name for name in taskmon.__all__ if not hasattr(taskmon, name)]
    assert not missing
    assert taskmon.Level.STALE == "stale" and f"{taskmon.FusionStrategy.K_OF_N}" == "k_of_n"
