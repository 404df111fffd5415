"""Shared fixtures of the test suite.

``real_fixtures`` is the folder of real robot recordings beside the project
(``../shared/fixtures/real``); tests that use it skip when it is absent, so
the suite passes on a machine without the data.
"""

from __future__ import annotations

from pathlib import Path

import pytest

REAL_FIXTURES = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "real"


@pytest.fixture(scope="session")
def real_fixtures() -> Path:
    if not REAL_FIXTURES.is_dir():
        pytest.skip(f"real fixtures not found at {REAL_FIXTURES}")
    return REAL_FIXTURES


@pytest.fixture(scope="session")
def birl_trials(real_fixtures: Path) -> dict:
    """The real BIRL Baxter pick-and-place bags, imported once per session through the bundled mapping:
    ``day2`` (the nominal day-2 trials), ``S02`` (a nominal day-1 trial), ``A02`` (a collision on the hand)."""
    folder = real_fixtures / "birl_baxter_pick_place"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    pytest.importorskip("rosbags")
    from taskmon.trial.bags import import_bag, load_mapping

    def load(bag: Path, outcome: int):  # type: ignore[no-untyped-def]
        trial = import_bag(bag, load_mapping("birl_baxter"), outcome=outcome).trial
        trial.name = bag.stem
        return trial

    return {"day2": [load(b, 0) for b in sorted((folder / "nominal").glob("day2_*.bag"))],
            "S02": load(folder / "nominal" / "day1_S02.bag", 0),
            "A02": load(folder / "anomalous" / "day1_A02_collision_on_hand.bag", 1)}


@pytest.fixture(autouse=True)
def _feature_cache_in_tmp(tmp_path_factory, monkeypatch):
    """Every test's disk feature cache is a fresh folder of its own, never the user's cache folder."""
    monkeypatch.setenv("TASKMON_CACHE_DIR", str(tmp_path_factory.mktemp("feature_cache")))


@pytest.fixture
def one_torch_thread():
    """The CPU is shared: torch's thread pool spinning on busy cores slows tiny models by 10x (modules that
    train small nets use it: ``pytestmark = pytest.mark.usefixtures("one_torch_thread")``)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
