"""Shared fixtures.

Real recordings live outside the repository (research licences: never packaged). Tests
find them through ``K2PI_DATA_DIR`` (default: ``../shared/data`` beside the checkout).
Where the data is absent, the tests that need it skip with the reason, unless
``K2PI_REQUIRE_DATA=1`` (set by ``.ci/run``) makes its absence a failure.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def data_root() -> Path:
    env = os.environ.get("K2PI_DATA_DIR")
    return Path(env) if env else REPO_ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The folder of real radar recordings; skips (or fails under K2PI_REQUIRE_DATA=1) if absent."""
    root = data_root()
    if not root.is_dir():
        msg = f"real radar data not found at {root} (set K2PI_DATA_DIR)"
        if os.environ.get("K2PI_REQUIRE_DATA") == "1":
            pytest.fail(msg)
        pytest.skip(msg)
    return root
