"""Tier 4: the fundamental model in the Match tab at 1280x720 in Chromium: the rectified
pair and the epipolar lines under titles that say so, no fusion controls, and a 3D view of
a planar pair that says it has no baseline."""

import pytest
from helpers import SCREENSHOTS
from test_match_tab_browser import matched, wait_for

pytestmark = pytest.mark.browser


def test_fundamental_shows_rectified_pair_epipolar_lines_and_no_planar_3d(page, tmp_path):
    matched(page, tmp_path, seed=9)
    assert "Image 0 warped onto image 1" in page.locator("#warped").inner_text()
    assert page.locator("#fusion_controls").is_visible()
    page.locator("#model").get_by_text("fundamental").click()
    wait_for(page, "info", r"inliers of the fundamental fit", timeout=20_000)
    page.locator("#fusion_controls").wait_for(state="hidden")  # F and E fuse nothing
    wait_for(page, "warped", "Rectified pair", timeout=10_000)
    wait_for(page, "fusion", "Epipolar lines of 20 inlier matches", timeout=10_000)
    page.wait_for_function(
        "() => ['fusion', 'warped'].every(id => { const i = document.querySelector(`#${id} img`);"
        " return i && i.complete && i.naturalWidth > 800; })",  # both images side by side
        timeout=10_000,
    )
    page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(path=str(SCREENSHOTS / "match_fundamental.png"))

    page.get_by_text("3D view (relative pose and triangulated inliers)").click()
    page.locator("#view3d").click()
    text = wait_for(page, "status", "No usable baseline", timeout=30_000)
    assert "homography explains" in text
    assert "points" not in page.locator("#view3d_link").inner_text()  # no viewer offered
    page.evaluate("window.scrollTo(0, 0)")
    page.screenshot(path=str(SCREENSHOTS / "match_planar_3d.png"))
