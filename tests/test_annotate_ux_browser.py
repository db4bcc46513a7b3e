"""Tier 4: the Annotate tab at 1280x720 in Chromium as an expert works: the suggestion
buttons wait for the matcher while the views stay on screen; the wheel zooms and a drag
pans a view."""

import io
import json
import re

import cv2
import numpy as np
import pytest
from helpers import SCREENSHOTS, write_pair
from PIL import Image
from test_annotate_browser import click_image, open_new_pair, wait_rows, wait_status

from app.annotate_gestures import NOTCH
from matchers.geometry import warp_points

pytestmark = pytest.mark.browser


def open_pair(page, tmp_path, project_name: str, seed: int = 5):
    """A new project with a synthetic pair added and opened; returns H_0to1."""
    path0, path1, H = write_pair(tmp_path, 640, 480, seed=seed)
    open_new_pair(page, "Dr. Test", project_name, path0, path1)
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


def on_screen(page, element_id: str, u: float, v: float) -> tuple[float, float]:
    """The page position of the centre of pixel (u, v) of the image a view shows."""
    image = page.locator(f"#{element_id} img").first
    width, height = image.evaluate("i => [i.naturalWidth, i.naturalHeight]")
    box = image.bounding_box()
    scale = min(box["width"] / width, box["height"] / height)  # object-fit: contain
    left = box["x"] + (box["width"] - width * scale) / 2
    top = box["y"] + (box["height"] - height * scale) / 2
    return left + (u + 0.5) * scale, top + (v + 0.5) * scale


def shown_pixels(page, element_id: str, old: np.ndarray | None = None) -> np.ndarray:
    """The RGB pixels of the image a view shows (once they differ from ``old``)."""
    for _ in range(50):
        page.wait_for_function(
            "id => { const i = document.querySelector(`#${id} img`); "
            "return i && i.complete && i.naturalWidth > 0; }",
            arg=element_id,
        )
        url = page.locator(f"#{element_id} img").first.evaluate("i => i.src")
        pixels = np.asarray(Image.open(io.BytesIO(page.request.get(url).body())).convert("RGB"))
        if old is None or pixels.shape != old.shape or np.any(pixels != old):
            return pixels
        page.wait_for_timeout(200)
    raise AssertionError(f"the image of {element_id} did not change")


def extent(page) -> np.ndarray:
    """(left, top, right, bottom) of the crop the status says view 0 shows."""
    found = re.search(
        r"showing x (\d+\.\d)-(\d+\.\d), y (\d+\.\d)-(\d+\.\d)", page.inner_text("#annotate_status")
    )
    return np.array(found.groups(), float)[[0, 2, 1, 3]]


def nearest_view(image: np.ndarray, left: float, top: float, scale: float) -> np.ndarray:
    """The 640 x 480 view of ``image`` that the formula of annotate.viewport gives: view pixel
    centre u shows original pixel round(left + (u + 0.5) / scale - 0.5)."""
    v, u = np.mgrid[:480, :640]
    x = np.round(left + (u + 0.5) / scale - 0.5).astype(int).clip(0, image.shape[1] - 1)
    y = np.round(top + (v + 0.5) / scale - 0.5).astype(int).clip(0, image.shape[0] - 1)
    return image[y, x]


def test_wheel_zooms_about_the_pointer_and_a_drag_pans_without_a_landmark(page, tmp_path):
    open_pair(page, tmp_path, "gesture-test", seed=15)
    image0 = np.asarray(Image.open(tmp_path / "pair15_0.png").convert("RGB"))
    page.locator("#view0").evaluate("e => e.scrollIntoView({block: 'center'})")
    before = shown_pixels(page, "view0")
    np.testing.assert_array_equal(before, image0)  # zoom 1: the whole 640 x 480 image
    page.screenshot(path=str(SCREENSHOTS / "annotate_zoom_before.png"))
    scrolled = page.evaluate("window.scrollY")

    page.mouse.move(*on_screen(page, "view0", 160, 120))
    page.mouse.wheel(0, -NOTCH)
    wait_status(page, r"Image 0 zoomed 1\.25x at the pointer")
    page.mouse.wheel(0, -NOTCH)  # two notches at once: one goes, the other waits for it
    page.mouse.wheel(0, -NOTCH)
    wait_status(page, r"Image 0 zoomed 1\.95x at the pointer")
    assert page.evaluate("window.scrollY") == scrolled  # the page did not scroll
    assert page.get_by_label("Zoom image 0").first.input_value() == "1.95"  # the slider
    zoomed = shown_pixels(page, "view0", before)
    command = json.loads(page.locator("#view_gesture textarea").input_value())
    fraction = np.array([command["fx"], command["fy"]])  # where the pointer is in the view
    np.testing.assert_allclose(fraction * (640, 480), (160.5, 120.5), atol=1.5)  # mouse: whole px
    left, top, right, bottom = extent(page)
    crop = np.array([right - left, bottom - top])
    np.testing.assert_allclose(crop, np.round(np.array([640, 480]) / 1.95))
    # the image point under the pointer at zoom 1 is under it still
    start = fraction * (640, 480) - fraction * crop
    np.testing.assert_allclose((left, top), start, atol=0.05)  # the status rounds to 0.1
    same = (zoomed == nearest_view(image0, *start, 640 / crop[0])).all(axis=2).mean()
    assert same > 0.99, same
    page.screenshot(path=str(SCREENSHOTS / "annotate_zoom_after.png"))

    start = on_screen(page, "view0", 400, 300)
    end = on_screen(page, "view0", 280, 210)  # 120 x 90 view pixels up and left
    page.mouse.move(*start)
    page.mouse.down()
    page.mouse.move(*end, steps=8)
    page.screenshot(path=str(SCREENSHOTS / "annotate_pan_dragging.png"))
    page.mouse.up()
    wait_status(page, "Image 0 panned")
    panned = shown_pixels(page, "view0", zoomed)
    (dx, dy), _ = cv2.phaseCorrelate(
        cv2.cvtColor(zoomed, cv2.COLOR_RGB2GRAY).astype(np.float64),
        cv2.cvtColor(panned, cv2.COLOR_RGB2GRAY).astype(np.float64),
    )
    assert abs(dx + 120) <= 1.5 and abs(dy + 90) <= 1.5  # the image followed the pointer
    page.wait_for_timeout(1000)  # the click after the drag would have placed a point
    assert "panned" in page.inner_text("#annotate_status")
    wait_rows(page, 0)

    left, top, right, bottom = extent(page)
    click_image(page, "view0", 320, 240)  # a plain click still places a point
    wait_status(page, "Point in image 0 at")
    status = page.inner_text("#annotate_status")
    x, y = map(float, re.search(r"at \((\d+\.\d), (\d+\.\d)\)", status).groups())
    assert abs(x - (left + 320.5 / 640 * (right - left) - 0.5)) < 0.1
    assert abs(y - (top + 240.5 / 480 * (bottom - top) - 0.5)) < 0.1
    click_image(page, "view1", 320, 240)
    wait_status(page, "Added landmark 1")
    wait_rows(page, 1)

    page.locator("#shortcuts").hover()  # outside the views the wheel scrolls the page
    scrolled = page.evaluate("window.scrollY")
    page.mouse.wheel(0, 200)
    page.wait_for_function("y => window.scrollY > y", arg=scrolled)


def changed_box(old: np.ndarray, new: np.ndarray) -> tuple[int, int, int, int]:
    """(left, top, right, bottom) of the view pixels that differ between two views."""
    ys, xs = np.nonzero(np.any(old != new, axis=2))
    return xs.min(), ys.min(), xs.max(), ys.max()


def test_a_click_at_zoom_2_places_the_landmark_and_leaves_the_view(page, tmp_path):
    open_pair(page, tmp_path, "click-zoom-test", seed=16)
    image0 = np.asarray(Image.open(tmp_path / "pair16_0.png").convert("RGB"))
    page.locator("#view0").evaluate("e => e.scrollIntoView({block: 'center'})")
    before = shown_pixels(page, "view0")
    zoom = page.get_by_label("Zoom image 0").first  # the slider's number box
    zoom.fill("2")
    zoom.blur()  # the slider releases: its number box loses focus
    wait_status(page, r"Image 0 zoomed 2x about the view's centre; showing x 160\.0-480\.0")
    zoomed = shown_pixels(page, "view0", before)
    np.testing.assert_array_equal(zoomed, nearest_view(image0, 160, 120, 2))

    click_image(page, "view0", 100, 400)  # image (160 + 100.5 / 2 - 0.5, 120 + 400.5 / 2 - 0.5)
    wait_status(page, r"Point in image 0 at \(209\.8, 319\.8\)")
    clicked = shown_pixels(page, "view0", zoomed)
    left, top, right, bottom = changed_box(zoomed, clicked)  # only the cross, where clicked
    assert 88 <= left and right <= 112 and 388 <= top and bottom <= 412
    page.screenshot(path=str(SCREENSHOTS / "annotate_click_at_zoom.png"))
    click_image(page, "view1", 300, 200)
    wait_status(page, "Added landmark 1")
    assert wait_rows(page, 1)[0][1:5] == ["209.75", "319.75", "300", "200"]
    marked = shown_pixels(page, "view0", clicked)
    left, top, right, bottom = changed_box(zoomed, marked)  # the marker "1", the view as it was
    assert 88 <= left and right <= 130 and 375 <= top and bottom <= 412
