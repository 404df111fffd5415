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
