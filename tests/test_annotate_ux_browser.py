"""Tier 4: the Annotate tab at 1280x720 in Chromium as an expert works: the suggestion
buttons wait for the matcher while the views stay on screen."""

import numpy as np
import pytest
from helpers import SCREENSHOTS, write_pair
from test_annotate_browser import click_image, wait_rows, wait_status

from matchers.geometry import warp_points

pytestmark = pytest.mark.browser


def open_pair(page, tmp_path, project_name: str, seed: int = 5):
    """A new project with a synthetic pair added and opened; returns H_0to1."""
    path0, path1, H = write_pair(tmp_path, 640, 480, seed=seed)
    page.get_by_role("tab", name="Annotate").click()
    page.locator("#annotator input, #annotator textarea").first.fill("Dr. Test")
    project = page.locator("#project input")
    project.fill(project_name)
    project.press("Enter")
    page.locator("#open_project").click()
    wait_status(page, project_name)
    page.locator("#annotate_file0 input[type=file]").set_input_files(str(path0))
    page.locator("#annotate_file1 input[type=file]").set_input_files(str(path1))
    page.locator("#annotate_file1 a, #annotate_file1 .file-name").first.wait_for()
    page.locator("#add_pair").click()
    wait_status(page, "Opened")
    return H


BUTTONS = ("suggest", "accept_suggestion", "reject_suggestion")


def disabled(page) -> list[bool]:
    return [page.locator(f"#{b}").is_disabled() for b in BUTTONS]


def test_suggestion_buttons_wait_for_the_matcher_and_the_views_stay(page, tmp_path):
    open_pair(page, tmp_path, "busy-test")
    assert disabled(page) == [False, False, False]
    page.locator("#suggest").click()
    wait_status(page, "Matching with .* for suggestions", timeout=10_000)
    assert disabled(page) == [True, True, True]
    view = page.locator("#view0 img").first
    assert view.is_visible() and view.evaluate("i => i.naturalWidth") > 0
    for which in ("view0", "view1"):  # no progress overlay over the images
        tracker = page.locator(f"#{which} [data-testid=status-tracker]")
        assert tracker.count() == 0 or "hide" in tracker.get_attribute("class")
    page.screenshot(path=str(SCREENSHOTS / "annotate_busy_buttons.png"))
    page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(path=str(SCREENSHOTS / "annotate_busy_views.png"))
    wait_status(page, r"\d+ suggestions from \d+ matches")
    page.wait_for_function("() => !document.querySelector('#suggest').disabled", timeout=10_000)
    assert disabled(page) == [False, False, False]


def test_annotate_this_pair_opens_it_in_the_annotate_tab(page, tmp_path):
    path0, path1, _ = write_pair(tmp_path, 640, 480, seed=11)
    page.locator("#file0 input[type=file]").set_input_files(str(path0))
    page.locator("#file1 input[type=file]").set_input_files(str(path1))
    page.locator("#preview1 img").first.wait_for()
    for _ in range(2):  # sent twice: the same pair, opened again
        page.get_by_role("tab", name="Match").click()
        page.locator("#to_annotate").click()
        page.locator("#annotate_status").wait_for()  # the tab is drawn once shown
        wait_status(page, "Opened pair11_0->pair11_1")
        tab = page.get_by_role("tab", name="Annotate")
        assert tab.get_attribute("aria-selected") == "true"
        assert page.locator("#project input").input_value() == "matched-pairs"
        assert page.locator("#pair input").input_value() == "pair11_0->pair11_1"
        page.locator("#view1 img").first.wait_for()
    page.locator("#pair input").click()
    assert page.get_by_role("option", name="pair11_0->pair11_1").count() == 1
    page.keyboard.press("Escape")
    page.screenshot(path=str(SCREENSHOTS / "annotate_this_pair.png"))


def click_view(page, element_id: str, u: float, v: float) -> None:
    """Click pixel (u, v) of a view, scrolled to the middle of the 720 px screen first."""
    page.locator(f"#{element_id}").evaluate("e => e.scrollIntoView({block: 'center'})")
    click_image(page, element_id, u, v)


def test_keys_and_the_live_fit_overlay(page, tmp_path):
    H = open_pair(page, tmp_path, "keys-test", seed=12)
    assert "Ctrl+Z" in page.locator("#shortcuts").inner_text()
    assert page.locator("#fit_overlay img").count() == 0
    for number, (x, y) in enumerate([[100, 100], [500, 120], [300, 380]], start=1):
        click_view(page, "view0", x, y)
        wait_status(page, "click its partner in image 1")
        click_view(page, "view1", *np.round(warp_points(np.array([[x, y]]), H)[0]))
        wait_status(page, f"Added landmark {number}")
    page.locator("#fit_overlay img").first.wait_for(timeout=10_000)  # from 3 landmarks

    click_view(page, "view0", 420, 300)
    wait_status(page, "Accept prediction")
    page.keyboard.press("Escape")
    wait_status(page, "Nothing selected")
    click_view(page, "view0", 420, 300)
    wait_status(page, "Accept prediction")
    page.keyboard.press("a")
    wait_status(page, "Added landmark 4")
    page.keyboard.press("Control+z")
    wait_status(page, "Undid the last edit")
    wait_rows(page, 3)
    page.keyboard.press("Control+y")
    wait_status(page, "Redid an edit")
    wait_rows(page, 4)
    page.locator("#fit_overlay").scroll_into_view_if_needed()
    page.screenshot(path=str(SCREENSHOTS / "annotate_fit_overlay.png"))

    page.keyboard.press("n")  # the only pair of the project: opened again
    wait_status(page, "Opened pair12_0->pair12_1")
    page.keyboard.press("Escape")
    wait_status(page, "Nothing selected")
    page.locator("#annotator input, #annotator textarea").first.press("n")  # typing: no key
    page.wait_for_timeout(1000)
    assert "Nothing selected" in page.locator("#annotate_status").inner_text()


def test_contrast_sliders_change_the_view_only(page, tmp_path):
    open_pair(page, tmp_path, "contrast-test", seed=13)
    page.get_by_text("Contrast of image 0 (display only)").click()
    before = page.locator("#view0 img").first.get_attribute("src")
    level = page.get_by_label("Level").first  # the number box of image 0's level slider
    level.fill("40")
    level.press("Enter")
    wait_status(page, "Image 0 shown with level 40, window 255", timeout=20_000)
    page.wait_for_function(
        "src => document.querySelector('#view0 img')?.getAttribute('src') !== src", arg=before
    )
    page.locator("#view0").evaluate("e => e.scrollIntoView({block: 'start'})")
    page.screenshot(path=str(SCREENSHOTS / "annotate_contrast.png"))


def test_accept_all_suggestions_but_the_unticked(page, tmp_path):
    from test_annotate_browser import wait_rows

    open_pair(page, tmp_path, "picks-test", seed=14)
    page.locator("#suggest").click()
    text = page.locator("#annotate_status")
    wait_status(page, r"\d+ suggestions from \d+ matches")
    count = int(text.inner_text().split(" suggestions")[0].split()[-1])
    picks = page.locator("#picks input[type=checkbox]")
    page.wait_for_function(
        "n => document.querySelectorAll('#picks input[type=checkbox]:checked').length === n",
        arg=count,
    )
    picks.nth(1).uncheck()  # S2 rejected
    page.locator("#picks").scroll_into_view_if_needed()
    page.screenshot(path=str(SCREENSHOTS / "annotate_picks.png"))
    page.locator("#accept_picked").click()
    wait_status(page, f"Added {count - 1} suggestions as landmarks .*rejected 1")
    assert len(wait_rows(page, count - 1)) > 0
    page.wait_for_function("() => !document.querySelector('#picks input[type=checkbox]')")
