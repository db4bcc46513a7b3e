"""Tier 4: the app in Debian's Chromium driven by Playwright, with no outbound traffic."""

import csv
import io
import json
import re
import time
import zipfile

import numpy as np
import pytest
from helpers import SCREENSHOTS, offline_page, replace_upload, write_pair
from PIL import Image

from app.cli import main as cli
from matchers.registry import DEFAULT_MATCHER

pytestmark = pytest.mark.browser


@pytest.fixture
def page(app_url):
    with offline_page() as (page, outside):
        page.goto(app_url, wait_until="load")
        yield page
    assert outside == [], f"the page tried to reach {outside}"


def info_text(page) -> str:
    return page.locator("#info").inner_text()


def wait_for_info(page, pattern: str, timeout: float = 60_000) -> re.Match:
    page.wait_for_function(
        "p => new RegExp(p).test(document.querySelector('#info').innerText)",
        arg=pattern,
        timeout=timeout,
    )
    return re.search(pattern, info_text(page))


def image_src(page, element_id: str) -> str:
    locator = page.locator(f"#{element_id} img").first
    locator.wait_for()
    return locator.get_attribute("src")


def test_match_reestimate_overlays_and_export(page, tmp_path):
    path0, path1, _ = write_pair(tmp_path, 640, 480)
    page.locator("#file0 input[type=file]").set_input_files(str(path0))
    page.locator("#file1 input[type=file]").set_input_files(str(path1))
    page.locator("#preview0 img").first.wait_for()
    page.locator("#preview1 img").first.wait_for()

    start = time.perf_counter()
    page.locator("#match").click()
    found = wait_for_info(page, rf"(\d+) matches with {DEFAULT_MATCHER}")
    page.locator("#matches img").first.wait_for()
    seconds = time.perf_counter() - start
    print(f"click to first result ({DEFAULT_MATCHER}, 640x480): {seconds:.2f} s")
    count = int(found[1])
    assert count > 50
    assert "affine fit" in info_text(page)
    page.screenshot(path=str(SCREENSHOTS / "match.png"), full_page=True)

    page.locator("#model").get_by_text("homography").click()  # re-fits at once
    inliers = int(wait_for_info(page, r"(\d+) inliers of the homography fit")[1])
    assert f"{count} matches" in info_text(page)  # the matches were kept, not recomputed

    before = image_src(page, "matches")
    page.locator("#inliers_only").click()
    page.wait_for_function(
        "b => document.querySelector('#matches img').getAttribute('src') !== b", arg=before
    )

    for mode in ("Checkerboard", "Difference", "False colour", "Edges"):
        before = image_src(page, "fusion")
        page.locator("#fusion_mode").get_by_text(mode, exact=True).click()
        page.wait_for_function(
            "b => document.querySelector('#fusion img').getAttribute('src') !== b", arg=before
        )
    page.screenshot(path=str(SCREENSHOTS / "overlays.png"), full_page=True)

    page.locator("#export").click()
    link = page.locator("#export_file a").first
    link.wait_for(timeout=60_000)
    with page.expect_download() as download_info:
        link.click()
    archive = zipfile.ZipFile(download_info.value.path())
    rows = list(csv.DictReader(io.StringIO(archive.read("matches.csv").decode())))
    assert len(rows) == count
    assert sum(int(r["inlier"]) for r in rows) == inliers
    assert {"transform.json", "warped.png", "fusion_checkerboard.png"} <= set(archive.namelist())

    # The export replays: its settings.json gives the same matches and fit from the CLI.
    settings = tmp_path / "settings.json"
    settings.write_bytes(archive.read("settings.json"))
    assert json.loads(settings.read_text())["estimator"]["model"] == "homography"
    replay = tmp_path / "replay"
    command = ["match", str(path0), str(path1), "--settings", str(settings), "--out", str(replay)]
    assert cli(command) == 0
    assert (replay / "matches.csv").read_bytes() == archive.read("matches.csv")
    exported = json.loads(archive.read("transform.json"))
    assert json.loads((replay / "transform.json").read_text())["matrix"] == exported["matrix"]


def test_example_gallery_and_a_bad_upload(page, tmp_path):
    page.locator("#examples").get_by_text("Shapes with landmarks: BIRL synthetic image").click()
    page.locator("#preview1 img").first.wait_for()
    page.locator("#match").click()
    wait_for_info(page, r"\d+ inliers of the affine fit")
    bad = tmp_path / "bad.png"
    bad.write_text("definitely not a PNG")
    replace_upload(page, "0", bad)
    page.locator("#status").get_by_text("not a recognised image").wait_for(timeout=30_000)
    page.screenshot(path=str(SCREENSHOTS / "bad_upload.png"), full_page=True)


def test_the_default_pre_alignment_registers_a_turned_image(page, tmp_path):
    path0, path1, _ = write_pair(tmp_path, 640, 480)
    turned = tmp_path / "turned.png"
    Image.fromarray(np.rot90(np.array(Image.open(path1)), 3)).save(turned)
    page.locator("#file0 input[type=file]").set_input_files(str(path0))
    page.locator("#file1 input[type=file]").set_input_files(str(turned))
    page.locator("#preview1 img").first.wait_for()
    page.locator("#match").click()
    wait_for_info(page, r"agrees with the global alignment")
    page.locator("#warped img").first.wait_for()
    page.screenshot(path=str(SCREENSHOTS / "prealign_global.png"), full_page=True)
