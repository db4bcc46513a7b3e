"""Shared fixtures: the development data folder, the app and a browser page of it."""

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


@pytest.fixture
def page(app_url):
    """A page of the app at 1280x720 in headless Chromium, offline; fails the test if the
    page tried to reach anything outside 127.0.0.1. Tests needing another size define
    their own ``page``."""
    from helpers import offline_page

    with offline_page(1280, 720) as (page, outside):
        page.goto(app_url, wait_until="load")
        yield page
    assert outside == [], f"the page tried to reach {outside}"
