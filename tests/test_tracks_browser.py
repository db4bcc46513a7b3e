"""Tier 4: the Tracks tab at 1280x720 in Chromium: the estimate before a run, Cancel during
one, the job stopping when its browser session ends, and a run without pairs explained."""

import re
import time

import pytest
from helpers import SCREENSHOTS, offline_page
from playwright.sync_api import expect
from test_app_tracks import long_clip, one_job_app, wait_until, zip_of  # noqa: F401 - fixtures
from test_tracks import synthetic_video

pytestmark = pytest.mark.browser


def wait_for_text(page, element_id: str, text: str, timeout: float = 60_000) -> str:
    page.wait_for_function(
        "([id, t]) => document.getElementById(id).innerText.includes(t)",
        arg=[element_id, text],
        timeout=timeout,
    )
    return page.locator(f"#{element_id}").inner_text()


def start_long_run(page, upload) -> None:
    """Upload a 40-frame clip, check the estimate of the default settings, run it and wait
    until it matches pairs."""
    page.get_by_role("tab", name="Tracks").click()
    page.locator("#tracks_file input[type=file]").set_input_files(str(upload))
    # Defaults: every 4th frame of 40, each with its next 10.
    wait_for_text(page, "tracks_estimate", "10 of 40 frames kept, 45 frame pairs to match")
    page.locator("#tracks_run").click()
    wait_for_text(page, "tracks_summary", "Running:")
    page.get_by_text("matched images").first.wait_for(timeout=120_000)


def test_the_estimate_shows_before_a_run_and_cancel_stops_it(page, long_clip):  # noqa: F811
    start_long_run(page, long_clip)
    estimate = page.locator("#tracks_estimate").inner_text()
    assert "about" in estimate and "s per pair" in estimate
    pressed = time.monotonic()
    page.locator("#tracks_cancel").click()
    status = wait_for_text(page, "tracks_summary", "Cancelled after")
    print(f"Cancel to cancelled status in the page: {time.monotonic() - pressed:.1f} s")
    assert "nothing was kept" in status
    assert page.locator("#tracks_viewer iframe").count() == 0
    page.screenshot(path=str(SCREENSHOTS / "tracks_cancelled.png"), full_page=True)


def test_the_job_stops_when_its_browser_session_ends(one_job_app, long_clip, monkeypatch):  # noqa: F811
    monkeypatch.setenv("GRADIO_HEARTBEAT_INTERVAL", "1")  # the server notices a closed page soon
    url, jobs = one_job_app
    with offline_page(1280, 720) as (page, outside):
        page.goto(url, wait_until="load")
        start_long_run(page, long_clip)
        assert jobs.counts() == (1, 0)
        page.close()
        closed = time.monotonic()
        wait_until(lambda: jobs.counts() == (0, 0), 60)
        print(f"page closed to job stopped: {time.monotonic() - closed:.1f} s")
    assert outside == []


def test_a_run_without_pairs_says_which_test_rejected_them(page, tmp_path):
    """Six SIFT frames, co-visible tracks 1000: the status names the test and the setting."""
    started = time.monotonic()
    synthetic_video(tmp_path, count=6)
    page.get_by_role("tab", name="Tracks").click()
    page.locator("#tracks_file input[type=file]").set_input_files(
        str(zip_of(tmp_path, tmp_path / "f.zip"))
    )
    page.get_by_role("combobox", name="Matcher").filter(visible=True).click()
    page.get_by_role("option", name="SIFT (sparse)", exact=True).click()
    for label, value in (
        ("Keep every N-th frame", "1"),
        ("Match with the next K frames", "3"),
        ("Pairs: frames apart, more than", "2"),
        ("Pairs: co-visible tracks", "1000"),
        ("Pairs: mean motion (px)", "10"),
    ):
        page.get_by_label(label).fill(value)
    wait_for_text(page, "tracks_estimate", "6 of 6 frames kept, 12 frame pairs to match")
    page.locator("#tracks_run").click()
    status = wait_for_text(page, "tracks_summary", "No pair selected", timeout=90_000)
    # 15 candidates: 9 at most 2 frames apart fail the gap, the other 6 co-visibility.
    assert "co-visibility rejected 6" in status
    advice = re.search(r"Try co-visible tracks \(M\) (\d+)\.", status)
    assert advice and 0 < int(advice[1]) < 1000
    summary = page.locator("#tracks_summary")
    expect(summary.get_by_text("co-visibility rejected 6", exact=False)).to_be_in_viewport()
    expect(summary.get_by_text(advice[0], exact=False)).to_be_in_viewport()
    page.screenshot(path=str(SCREENSHOTS / "tracks_no_pairs.png"))
    print(f"upload to the explained status: {time.monotonic() - started:.1f} s")
