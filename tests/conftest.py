"""Shared fixtures. Tests that need ../shared/data skip outside CI when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def sample_data_root() -> Path:
    return Path(os.environ.get("RELOC_SAMPLE_DATA", REPO_ROOT.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def sample_data() -> Path:
    """Root of the real sample data; fails in CI (RELOC_REQUIRE_SAMPLE_DATA=1), else skips."""
    root = sample_data_root()
    if not root.is_dir():
        if os.environ.get("RELOC_REQUIRE_SAMPLE_DATA") == "1":
            pytest.fail(f"sample data required but not found at {root}")
        pytest.skip(f"sample data not found at {root} (set RELOC_SAMPLE_DATA)")
    return root
