"""Tier 4: an expert annotates a pair in Debian's Chromium: places, moves, deletes and
undoes landmarks, accepts a predicted partner and a matcher's suggestion, exports ANHIR."""

import csv
import re

import numpy as np
import pytest
from helpers import SCREENSHOTS, offline_page, write_pair
from playwright.sync_api import TimeoutError as PlaywrightTimeout

from matchers.geometry import warp_points

pytestmark = pytest.mark.browser


@pytest.fixture
def page(app_url):
    with offline_page(1500, 1700) as (page, outside):
        page.goto(app_url, wait_until="load")
        yield page
    assert outside == [], f"the page tried to reach {outside}"


def status(page) -> str:
    return page.locator("#annotate_status").inner_text()


def wait_status(page, pattern: str, timeout: float = 60_000) -> None:
    page.wait_for_function(
        "p => new RegExp(p).test(document.querySelector('#annotate_status').innerText)",
        arg=pattern,
        timeout=timeout,
    )


def click_image(page, element_id: str, u: float, v: float) -> None:
    """Click the centre of pixel (u, v) of the image shown in ``element_id``."""
    image = page.locator(f"#{element_id} img").first
    image.wait_for()
    page.wait_for_function(  # a redraw swaps the source: wait until it is decoded
        "id => { const i = document.querySelector(`#${id} img`); "
        "return i && i.complete && i.naturalWidth > 0; }",
        arg=element_id,
    )
    width, height = image.evaluate("i => [i.naturalWidth, i.naturalHeight]")
    box = image.bounding_box()
    scale = min(box["width"] / width, box["height"] / height)  # object-fit: contain
    left = box["x"] + (box["width"] - width * scale) / 2
    top = box["y"] + (box["height"] - height * scale) / 2
    page.mouse.click(left + (u + 0.5) * scale, top + (v + 0.5) * scale)


ROWS = "#qa_table [role=row].virtual-row"  # gradio's dataframe renders rows as a virtual list


def table(page) -> list[list[str]]:
    rows = page.locator(ROWS)
    return [
        [c.strip() for c in rows.nth(i).locator("[role=gridcell]").all_inner_texts()]
        for i in range(rows.count())
    ]


def wait_rows(page, count: int) -> list[list[str]]:
    """The rows on screen, once the table holds ``count`` (its grid counts the header)."""
    page.wait_for_function(
        "n => document.querySelector('#qa_table [role=grid]')"
        "?.getAttribute('aria-rowcount') === String(n + 1)",
        arg=count,
        timeout=30_000,
    )
    return table(page)


def open_new_pair(page, annotator: str, name: str, path0, path1) -> None:
    """As an annotator: open project ``name`` in the Annotate tab, add the pair and open it."""
    page.get_by_role("tab", name="Annotate").click()
    page.locator("#annotator input, #annotator textarea").first.fill(annotator)
    open_project(page, name)
    add_pair(page, path0, path1)


def open_project(page, name: str) -> None:
    """Type ``name`` into the project box and press Open project (again if the click beat
    the box taking the name)."""
    project = page.locator("#project input")
    for attempt in range(3):
        project.fill(name)
        project.press("Enter")
        page.locator("#open_project").click()
        try:
            wait_status(page, f"Project \\*?\\*?{re.escape(name)}", timeout=15_000)
            return
        except PlaywrightTimeout:
            if attempt == 2:
                raise


def add_pair(page, path0, path1) -> None:
    """Into the open project, through the "Add a pair" section (open on a new project,
    closed after a pair is added)."""
    try:
        page.locator("#add_pair").wait_for(state="visible", timeout=3_000)
    except PlaywrightTimeout:
        page.get_by_text("Add a pair", exact=True).click()
    for number, path in enumerate((path0, path1)):  # one after the other, as a user uploads
        box = f"#annotate_file{number}"
        page.locator(f"{box} input[type=file]").set_input_files(str(path))
        page.locator(f"{box} a, {box} .file-name").first.wait_for()
    page.locator("#add_pair").click()
    wait_status(page, "Opened")


def test_annotate_a_pair_and_export_anhir(page, tmp_path):
    path0, path1, H = write_pair(tmp_path, 640, 480)
    open_new_pair(page, "Dr. Test", "browser-test", path0, path1)

    # Three landmarks clicked in image 0, then image 1 (focus alternates).
    placed = np.array([[100.0, 100.0], [500.0, 120.0], [300.0, 380.0]])
    for number, (x, y) in enumerate(placed, start=1):
        click_image(page, "view0", x, y)
        wait_status(page, "click its partner in image 1")
        u, v = np.round(warp_points(np.array([[x, y]]), H)[0])
        click_image(page, "view1", u, v)
        wait_status(page, f"Added landmark {number}")
    rows = wait_rows(page, 3)
    assert [float(c) for c in rows[0][1:5]] == [
        100.0,
        100.0,
        *np.round(warp_points(placed[:1], H)[0]),
    ]
    assert all(r[-1] == "Dr. Test" for r in rows)

    # A fourth point: its partner predicted from the fit and refined by correlation.
    click_image(page, "view0", 420, 300)
    wait_status(page, "Accept prediction")
    page.screenshot(path=str(SCREENSHOTS / "annotate_prediction.png"), full_page=True)
    page.locator("#accept_prediction").click()
    wait_status(page, "Added landmark 4")
    fourth = [float(c) for c in wait_rows(page, 4)[3][1:5]]
    truth = warp_points(np.array([[420.0, 300.0]]), H)[0]
    assert np.hypot(fourth[2] - truth[0], fourth[3] - truth[1]) < 1.0

    # Select landmark 1 by its marker and move its image-0 point.
    click_image(page, "view0", 101, 99)
    wait_status(page, "Selected landmark 1")
    click_image(page, "view0", 110, 95)
    wait_status(page, "Moved landmark 1 in image 0")
    assert [float(c) for c in table(page)[0][1:3]] == [110.0, 95.0]

    # Delete landmark 2, then undo the deletion.
    click_image(page, "view1", *np.round(warp_points(placed[1:2], H)[0]))
    wait_status(page, "Selected landmark 2")
    page.locator("#delete").click()
    wait_status(page, "Deleted landmark 2")
    assert len(wait_rows(page, 3)) == 3
    page.locator("#undo").click()
    wait_status(page, "Undid")
    wait_rows(page, 4)

    # A matcher's suggestion, accepted.
    page.locator("#suggest").click()
    wait_status(page, r"\d+ suggestions from \d+ matches")
    page.screenshot(path=str(SCREENSHOTS / "annotate_suggestions.png"), full_page=True)
    page.locator("#accept_suggestion").click()
    wait_status(page, "Added landmark 5")
    rows = wait_rows(page, 5)
    suggested = np.array([[float(c) for c in rows[4][1:5]]])
    assert np.linalg.norm(warp_points(suggested[:, :2], H) - suggested[:, 2:]) < 3.0

    page.locator("#export_format").get_by_text("anhir", exact=True).click()
    page.locator("#export_landmarks").click()
    files = {}
    for name in ("source", "target"):
        link = page.locator(f"#exported a[download$='_{name}.csv']")
        link.wait_for(timeout=30_000)
        with page.expect_download() as download:
            link.click()
        with open(download.value.path(), newline="") as handle:
            files[name] = list(csv.reader(handle))
    assert files["source"][0] == ["", "X", "Y"] and len(files["source"]) == 6
    exported = [
        [float(s[1]), float(s[2]), float(t[1]), float(t[2])]
        for s, t in zip(files["source"][1:], files["target"][1:], strict=True)
    ]
    shown = [[float(c) for c in row[1:5]] for row in table(page)]
    np.testing.assert_allclose(exported, shown, atol=0.006)  # the table rounds to 0.01
    page.screenshot(path=str(SCREENSHOTS / "annotate.png"), full_page=True)


@pytest.mark.data
def test_sample_project_qa_and_evaluation(page, data_dir):
    page.get_by_role("tab", name="Annotate").click()
    page.locator("#samples").click()
    wait_status(page, "Sample projects ready: birl")
    open_project(page, "birl")
    page.locator("#pair input").click()
    page.get_by_role("option", name="Rat-Kidney_PanCytokeratin->Rat-Kidney_HE").click()
    wait_status(page, "Opened Rat-Kidney")
    rows = wait_rows(page, 69)  # (the first dozen are on screen)
    assert rows and all(r[-1] == "import:pairs-imgs-lnds_histol.csv" for r in rows)
    page.screenshot(path=str(SCREENSHOTS / "annotate_birl.png"), full_page=True)

    page.get_by_role("tab", name="Evaluate").click()
    choice = page.locator("#eval_project input")
    choice.fill("birl")
    choice.press("Enter")
    page.locator("#evaluate").click()
    page.locator("#eval_plot img").first.wait_for(timeout=120_000)
    assert "2 pairs of birl" in page.locator("#eval_note").inner_text()
    page.screenshot(path=str(SCREENSHOTS / "evaluate.png"), full_page=True)
