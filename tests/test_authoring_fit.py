"""``taskmon fit`` checks the expectation bounds against the nominal training trials.

A bound that a nominal training trial breaks is a mistake in the task YAML (or in the data): fit warns,
naming the trial, the action and the time; ``--strict`` makes it an error at the bound's line and writes
no models.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from taskmon.cli import main
from taskmon.errors import TaskModelError
from taskmon.pipeline.fit import detectors_for, fit_task
from taskmon.simulator import simulate_dataset
from taskmon.task import load_task
from taskmon.task.loading import bundled_tasks_dir

BOOKSHELF = (bundled_tasks_dir() / "bookshelf_place.yaml").read_text()
FORCE = "signal: wrench.fz\n        above: 1.8\n"


@pytest.fixture(scope="module")
def nominal(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("fitbounds") / "bookshelf"
    simulate_dataset("bookshelf_place", 3, 11, out, failure_rate=0.0, size=(160, 120), workers=1)
    return out


def task_with(tmp_path: Path, bound: str) -> tuple[Path, int, int]:
    """The bookshelf task with the approach's force bound replaced; the line and column of the new value."""
    text = BOOKSHELF.replace(FORCE, f"signal: wrench.fz\n        above: {bound}\n", 1)
    path = tmp_path / "task.yaml"
    path.write_text(text)
    at = text.index(f"above: {bound}") + len("above: ")
    return path, text.count("\n", 0, at) + 1, at - (text.rfind("\n", 0, at) + 1) + 1


def expectations_only(path: Path):
    return detectors_for(load_task(path), ["expectations"])


def test_bundled_bounds_hold_on_nominal_trials(nominal: Path, tmp_path: Path) -> None:
    task, detectors = detectors_for(load_task("bookshelf_place"), ["expectations"])
    result = fit_task(task, nominal, tmp_path / "m", detectors=detectors, progress=False)
    assert result.violations == []


def test_bound_every_nominal_trial_breaks_is_a_warning(nominal: Path, tmp_path: Path,
                                                       caplog: pytest.LogCaptureFixture) -> None:
    path, _, _ = task_with(tmp_path, "50")
    task, detectors = expectations_only(path)
    with caplog.at_level("WARNING", logger="taskmon"):
        result = fit_task(task, nominal, tmp_path / "m", detectors=detectors, progress=False)
    assert (tmp_path / "m" / "models.json").exists()
    train = {t.name for t in result.data.nominal_train}
    assert {v.trial for v in result.violations} == train  # each nominal training trial, once
    for v in result.violations:
        assert v.expectation == "holding_book_force" and v.action == "approach"
        assert 0.2 <= v.trial_time <= 3.0  # after after_s, inside the approach
        assert v.bound == 50.0
        assert f"nominal training trial {v.trial}" in v.message()
        assert "in action 'approach'" in v.message() and "expected above 50.00 N" in v.message()
    assert sum("breaks a bound" in r.getMessage() for r in caplog.records) == len(train)
    assert sum("breaks a bound" in w for w in result.warnings) == len(train)


def test_strict_makes_it_an_error_at_the_bound(nominal: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                               ) -> None:
    path, line, column = task_with(tmp_path, "50")
    task, detectors = expectations_only(path)
    with pytest.raises(TaskModelError) as caught:
        fit_task(task, nominal, tmp_path / "m", detectors=detectors, progress=False, strict=True)
    assert not (tmp_path / "m").exists()
    assert all(p.line == line and p.column == column for p in caught.value.problems)
    code = main(["-q", "fit", "--task", str(path), "--trials", str(nominal), "--out", str(tmp_path / "cli"),
                 "--detectors", "expectations", "--strict", "--quiet"])
    err = capsys.readouterr().err
    assert code == 1 and "Traceback" not in err
    assert f"{path}:{line}:{column}: actions[0].expectations[0].above: nominal training trial" in err
    assert not (tmp_path / "cli").exists()


def test_bound_with_room_gives_no_warning(nominal: Path, tmp_path: Path) -> None:
    path, _, _ = task_with(tmp_path, "0.5")
    task, detectors = expectations_only(path)
    result = fit_task(task, nominal, tmp_path / "m", detectors=detectors, progress=False, strict=True)
    assert result.violations == []
