"""Shared fixtures: the development data folder."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")  # before any test imports gradio

DATA = Path(
    os.environ.get("MATCHANYTHING_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
)


@pytest.fixture
def data_dir() -> Path:
    """``../shared/data``; the test is skipped when it is absent (as on a user's machine)."""
    if not DATA.is_dir():
        pytest.skip(f"development data not found at {DATA}")
    return DATA


@pytest.fixture(scope="session")
def app_database(tmp_path_factory) -> Path:
    """The annotation database of the app that ``app_url`` serves."""
    return tmp_path_factory.mktemp("annotations") / "gt.sqlite"


@pytest.fixture(scope="session")
def app_url(app_database):
    """The app served in this process on a free local port, as ``matchanything serve`` does."""
    from app.server import launch
    from app.viewers import free_port

    demo = launch(port=free_port(), block=False, database=app_database)
    yield demo.local_url
    demo.close()
