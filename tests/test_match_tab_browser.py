"""Tier 4: the Match and Evaluate tabs at 1280x720 in Chromium: re-fits at once, stale
results flagged, errors in the status box over cleared views, the registration on the
first screen, the examples gallery."""

import re
import time

import pytest
from helpers import SCREENSHOTS, replace_upload, write_pair

from annotate.project import import_image
from annotate.store import LandmarkStore

pytestmark = pytest.mark.browser


def wait_for(page, element_id: str, pattern: str, timeout: float = 60_000) -> str:
    """The text of ``#element_id`` once it matches ``pattern``."""
    page.wait_for_function(
        "([id, p]) => new RegExp(p).test(document.getElementById(id).innerText)",
        arg=[element_id, pattern],
        timeout=timeout,
    )
    return page.locator(f"#{element_id}").inner_text()


def pick(page, element_id: str, option: str) -> None:
    page.locator(f"#{element_id} input").first.click()
    page.get_by_role("option", name=option, exact=True).click()


def matched(page, tmp_path, seed=5) -> int:
    """Upload a synthetic pair, match it without pre-alignment; the match count."""
    path0, path1, _ = write_pair(tmp_path, 640, 480, seed=seed)
    page.locator("#file0 input[type=file]").set_input_files(str(path0))
    page.locator("#file1 input[type=file]").set_input_files(str(path1))
    page.locator("#preview1 img").first.wait_for()
    page.locator("#prealign").get_by_text("None", exact=True).click()
    page.locator("#match").click()
    text = wait_for(page, "info", r"inliers of the affine fit")
    wait_for(page, "status", "✓")
    return int(re.search(r"(\d+) matches", text)[1])


def test_fit_settings_refit_at_once_and_matching_settings_mark_the_result_stale(page, tmp_path):
    count = matched(page, tmp_path)
    start = time.perf_counter()
    page.locator("#model").get_by_text("homography").click()
    text = wait_for(page, "info", r"inliers of the homography fit", timeout=10_000)
    seconds = time.perf_counter() - start
    print(f"model change to re-fitted summary: {seconds:.2f} s")  # no Match press needed
    assert f"{count} matches" in text and "perspective" in text  # the same matches re-fitted

    pick(page, "method", "lmeds")
    wait_for(page, "info", r"homography fit \(lmeds", timeout=10_000)
    page.locator("#threshold input[type=number]").fill("6")
    page.locator("#threshold input[type=number]").press("Enter")
    wait_for(page, "info", r"lmeds, 6 px", timeout=10_000)

    pick(page, "matcher", "SIFT (sparse)")
    wait_for(page, "status", "Settings changed — press Match")
    page.locator("#model").get_by_text("affine").click()  # a re-fit keeps the flag
    wait_for(page, "info", r"affine fit", timeout=10_000)
    page.wait_for_timeout(500)
    assert "Settings changed" in page.locator("#status").inner_text()
    page.screenshot(path=str(SCREENSHOTS / "match_stale.png"))
    page.locator("#match").click()
    wait_for(page, "info", r"matches with sift")
    assert "Settings changed" not in wait_for(page, "status", "inliers|unreliable")

    other, _, _ = write_pair(tmp_path, 320, 240, seed=4)  # another image: stale as well
    replace_upload(page, "1", other)
    wait_for(page, "status", "Settings changed — press Match")
    page.locator("#model").get_by_text("similarity").click()
    wait_for(page, "info", r"similarity fit", timeout=10_000)
    page.wait_for_timeout(500)
    assert "Settings changed" in page.locator("#status").inner_text()


def test_a_failed_run_clears_the_old_views_and_says_what_to_try(page, tmp_path):
    matched(page, tmp_path, seed=6)
    bad = tmp_path / "notes.png"
    bad.write_text("not an image at all")
    replace_upload(page, "0", bad)
    text = wait_for(page, "status", "not a recognised image")
    assert "Try another file" in text
    page.locator("#match").click()
    wait_for(page, "status", "Error")
    page.wait_for_function("() => !document.querySelector('#fusion img')", timeout=10_000)
    for view in ("#fusion", "#warped", "#matches"):
        assert page.locator(f"{view} img").count() == 0
        assert "Error" not in page.locator(view).inner_text()  # no badge over an old view
    assert page.locator(".toast-body").count() == 0  # the status box, not a fading toast
    assert wait_for(page, "info", "^$") == ""  # no summary of the previous pair
    page.screenshot(path=str(SCREENSHOTS / "match_error.png"))

    page.locator("#matcher input").first.click()
    page.get_by_role("option", name=re.compile("MatchAnything-ELoFTR")).click()
    path0, _, _ = write_pair(tmp_path, 320, 240, seed=7)
    replace_upload(page, "0", path0)
    wait_for(page, "status", "Image 0: pair7_0.png")
    page.locator("#match").click()
    text = wait_for(page, "status", "Error")
    assert "not found" in text and "pick another matcher" in text


def test_the_registration_comes_first_and_file_names_are_readable(page, tmp_path):
    matched(page, tmp_path, seed=8)
    page.evaluate("window.scrollTo(0, 0)")
    fusion = page.locator("#fusion img").first.bounding_box()
    warped = page.locator("#warped img").first.bounding_box()
    matches = page.locator("#matches").bounding_box()
    assert fusion["y"] + fusion["height"] <= 720 and warped["y"] + warped["height"] <= 720
    assert matches["y"] > fusion["y"]
    stem = page.locator("#file0 .stem")
    assert stem.inner_text() == "pair8_0"
    assert stem.evaluate("e => e.scrollWidth <= e.clientWidth + 1")  # not cut off
    text = page.locator("#info").inner_text()
    assert re.search(r"rotation -?\d+\.\d°, scale [\d.]+ × [\d.]+, shear", text)
    page.screenshot(path=str(SCREENSHOTS / "match_first_screen.png"))


def test_the_examples_gallery_shows_labelled_thumbnails_and_loads_a_pair(page):
    gallery = page.locator("#examples")
    gallery.locator("img").first.wait_for()
    label = gallery.locator("label").first.bounding_box()
    first = gallery.locator(".thumbnail-item").first.bounding_box()
    assert first["y"] >= label["y"] + label["height"]  # below the gallery's label, not behind
    assert gallery.locator("img").count() == 6
    assert "Medical: CT - MR" in gallery.inner_text()
    gallery.get_by_text("Medical: CT - MR").click()
    page.locator("#preview1 img").first.wait_for()
    assert page.locator("#file0 .stem").inner_text() == "ct_mr_1"
    assert page.locator("#file1 .stem").inner_text() == "ct_mr_2"


def test_evaluate_offers_installed_matchers_and_the_projects_model(page, app_database, tmp_path):
    path0, path1, H = write_pair(tmp_path, 400, 300, seed=9)
    with LandmarkStore(app_database) as store:
        pair = store.add_pair(
            "one-pair", "p", import_image(store, path0), import_image(store, path1)
        )
        for x, y in ((50, 60), (300, 80), (200, 250), (120, 200)):
            u, v, w = H @ (x, y, 1)
            store.add(pair, x, y, u / w, v / w, "test")
        store.set_project_model("scene", "fundamental")
    page.get_by_role("tab", name="Evaluate").click()
    assert page.locator("#eval_table").count() == 0 or not page.locator("#eval_table").is_visible()
    matchers = page.locator("#eval_matchers").inner_text()
    assert "weights missing" not in matchers and "SIFT" in matchers
    missing = page.locator("#eval_missing").inner_text()
    assert "MatchAnything-ELoFTR" not in matchers and "MatchAnything-ELoFTR" in missing
    assert "lacks matchanything_eloftr.ckpt (eloftr)" in missing and "((" not in missing
    pick(page, "eval_project", "scene")
    page.wait_for_function(
        "() => document.querySelector('#eval_model input[value=fundamental]').checked"
    )
    pick(page, "eval_project", "one-pair")
    page.wait_for_function(
        "() => document.querySelector('#eval_model input[value=affine]').checked"
    )
    page.locator("#eval_matchers").get_by_text("SIFT (sparse)", exact=True).click()
    page.locator("#evaluate").click()
    text = wait_for(page, "eval_note", r"scored with")
    assert "1 pair of one-pair scored with the affine model" in text
    page.locator("#eval_table").wait_for(state="visible")
    page.screenshot(path=str(SCREENSHOTS / "evaluate_one_pair.png"), full_page=True)


def test_the_match_count_is_readable_and_the_lines_are_a_subset(page, tmp_path):
    """The matches view draws at most 200 lines and its caption says how many of how many,
    in the bottom-left corner (clear of the panel's label), at least 10 px high on screen."""
    import cv2
    import numpy as np

    from matchers.render import put_caption

    count = matched(page, tmp_path)
    assert count > 200  # so that the view shows a subset
    panel = page.locator("#matches")
    panel.scroll_into_view_if_needed()
    assert "at most 200 drawn" in panel.inner_text()
    image = panel.locator("img").first
    response = page.request.get(image.get_attribute("src"))
    shown = cv2.imdecode(np.frombuffer(response.body(), np.uint8), cv2.IMREAD_COLOR)
    canvas = shown[:-40]  # the 40-px legend strip below
    caption = np.zeros_like(canvas)
    put_caption(caption, f"showing 200 of {count} matches")
    strokes = (caption >= 235).all(axis=2)
    assert ((canvas[strokes] >= 200).all(axis=1)).mean() > 0.9  # the page shows that caption
    rows = np.where(strokes.any(axis=1))[0]
    assert rows[0] > canvas.shape[0] / 2  # the bottom half: the label chip is at the top
    scale = image.bounding_box()["width"] / shown.shape[1]
    height = (rows[-1] - rows[0] + 1) * scale
    print(f"caption {height:.1f} px high on screen ({count} matches, 200 drawn)")
    assert height >= 10
