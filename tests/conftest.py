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
