"""Shared fixtures: the development data folder."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

DATA = Path(
    os.environ.get("MATCHANYTHING_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
)


@pytest.fixture
def data_dir() -> Path:
    """``../shared/data``; the test is skipped when it is absent (as on a user's machine)."""
    if not DATA.is_dir():
        pytest.skip(f"development data not found at {DATA}")
    return DATA
