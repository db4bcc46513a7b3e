"""The Annotate tab's logic without a browser: zoomed clicks land on the right pixel,
selection, moves, redo, annotator identity and comparison."""

from types import SimpleNamespace

import gradio as gr
import numpy as np
import pytest
from helpers import write_pair
from PIL import Image

from annotate import project
from annotate.session import AnnotateSession
from annotate.store import LandmarkStore, StoreError
from annotate.viewport import Viewport
from app.annotate_tab import annotator_name
from matchers import Matches, create_matcher
from matchers.base import Matcher
from matchers.settings import MatchSettings


@pytest.fixture
def opened(tmp_path):
    path0, path1, H = write_pair(tmp_path, 640, 480)
    store = LandmarkStore(tmp_path / "gt.sqlite")
    pair = store.add_pair(
        "p", "a-b", project.import_image(store, path0), project.import_image(store, path1)
    )
    session = AnnotateSession()
    session.open_pair(store, pair)
    yield session, store, pair
    store.close()


@pytest.mark.parametrize("zoom", [1, 3, 8])
def test_view_pixels_and_image_pixels_map_both_ways(zoom):
    viewport = Viewport.around((1000, 700), zoom, (10.0, 690.0))  # clamped at a corner
    assert viewport.left == 0 and viewport.top + viewport.height == 700
    for u, v in ((0, 0), (37, 12), (viewport.display_size[0] - 1, 5)):
        x, y = viewport.to_image(u, v)
        np.testing.assert_allclose(viewport.to_view(x, y), (u, v), atol=1e-9)
    assert viewport.display_size[0] == pytest.approx(640, abs=1)
    assert viewport.sx == pytest.approx(0.64 * zoom, rel=0.01)


def test_zoomed_clicks_place_subpixel_landmarks_and_select_move_redo(opened):
    session, store, pair = opened
    session.click(store, 0, 100, 100, "ann")  # view = image at zoom 1 (640 px wide)
    session.zoom_to(1, 8)
    session.pan(1, 0.1, 0.2)  # centre (300, 200)
    message = session.click(store, 1, 321, 162, "ann")  # 8 view px per image px
    assert message == "Added landmark 1."
    (mark,) = store.landmarks(pair)
    viewport = session.viewport(1)
    assert (mark.x1, mark.y1) == pytest.approx(viewport.to_image(321, 162))
    assert mark.x1 % 1 != 0  # finer than a pixel
    assert "Selected landmark 1" in session.click(store, 0, 102, 99, "ann")
    assert session.click(store, 0, 200, 50, "bob") == "Moved landmark 1 in image 0."
    assert (store.landmarks(pair)[0].x0, store.landmarks(pair)[0].y0) == (200, 50)
    assert session.undo(store) == "Undid the last edit." and store.landmarks(pair)[0].x0 == 100
    assert session.redo(store) == "Redid an edit." and store.landmarks(pair)[0].x0 == 200
    assert session.redo(store) == "Nothing to redo."
    with pytest.raises(StoreError, match="Select a landmark"):
        session.delete_selected(store, "ann")
    with pytest.raises(StoreError, match="no landmark in row 5"):
        session.select_row(store, 4)


def test_a_click_at_zoom_leaves_the_view_and_the_slider_zooms_about_its_centre(opened):
    session, store, pair = opened
    assert session.zoom_to(0, 2) == (
        "Image 0 zoomed 2x about the view's centre; showing x 160.0-480.0, y 120.0-360.0."
    )
    session.pan(0, 0.25, 0)
    view0 = session.viewport(0)
    assert (view0.left, view0.top) == (80, 120)
    # at (80 + 100.5 / 2 - 0.5, 120 + 400.5 / 2 - 0.5)
    assert session.click(store, 0, 100, 400, "ann").startswith("Point in image 0 at (129.8, 319.8)")
    assert session.viewport(0) == view0
    session.click(store, 1, 500, 60, "ann")  # zoom 1: view pixels are image pixels
    (mark,) = store.landmarks(pair)
    assert (mark.x0, mark.y0, mark.x1, mark.y1) == (129.75, 319.75, 500, 60)
    assert session.viewport(0) == view0

    session.zoom_to(1, 4)  # x 240-400, y 180-300: the partner (500, 60) is outside
    assert "Selected landmark 1" in session.click(store, 0, 100, 400, "ann")  # its marker
    assert session.viewport(0) == view0  # the view clicked stays ...
    view1 = session.viewport(1)  # ... the other brings the partner in
    assert (view1.left, view1.top) == (420, 0) and view1.to_view(500, 60) == (321.5, 241.5)
    assert session.click(store, 1, 300, 100, "ann") == "Moved landmark 1 in image 1."
    assert session.viewport(1) == view1
    session.click(store, 0, 100, 400, "ann")  # the partner is in sight: nothing moves
    assert (session.viewport(0), session.viewport(1)) == (view0, view1)

    session.zoom_to(0, 4)
    assert session.viewport(0).centre == view0.centre == (240, 240)


def test_annotators_are_compared_on_the_same_pair(opened):
    session, store, pair = opened
    for offset, who in ((0.0, "alice"), (1.5, "bob")):
        for x, y in ((50, 60), (300, 200), (500, 400)):
            store.add(pair, x + offset, y, x + 10 + 2 * offset, y + 5, who)
    text = session.compare(store, "alice", "bob")
    assert "3 landmarks in common" in text and "image 1: mean 3.00 px" in text
    assert "need landmarks" in session.compare(store, "alice", "carol")


def test_the_login_name_wins_and_a_name_is_required():
    assert annotator_name("typed", SimpleNamespace(username="alice")) == "alice"
    assert annotator_name("  Dr. Who ", SimpleNamespace(username=None)) == "Dr. Who"
    with pytest.raises(gr.Error, match="Enter your name"):
        annotator_name("", SimpleNamespace(username=None))


class ScrambledSift(Matcher):
    """SIFT's matches with image 1's points shuffled: what a matcher lost across modalities
    returns."""

    def _match(self, image0, image1):
        found = create_matcher("sift").match(image0, image1)
        order = np.random.default_rng(0).permutation(len(found))
        return Matches(found.kpts0, found.kpts1[order], found.confidence)


def test_suggestions_warn_when_chance_explains_the_fit(opened):
    session, store, _ = opened
    message = session.suggest(store, create_matcher("sift"), MatchSettings("sift"))
    assert message.endswith("accept or reject S1.") and session.suggestions
    scrambled = session.suggest(store, ScrambledSift(), MatchSettings("sift", prealign="none"))
    assert "paired at random: treat this transform as unreliable" in scrambled


def test_suggestions_on_a_turned_pair_land_on_their_partners(tmp_path):
    from matchers.geometry import warp_points

    path0, path1, H = write_pair(tmp_path, 640, 480)
    turned = tmp_path / "turned.png"
    Image.fromarray(np.rot90(np.array(Image.open(path1)))).save(turned)  # counter-clockwise
    turn = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 639.0], [0.0, 0.0, 1.0]])
    with LandmarkStore(tmp_path / "gt.sqlite") as store:
        images = [project.import_image(store, path) for path in (path0, turned)]
        session = AnnotateSession()
        session.open_pair(store, store.add_pair("p", "turned", *images))
        message = session.suggest(store, create_matcher("eloftr-tiny"), MatchSettings())
    assert message.endswith("accept or reject S1.") and session.suggestions
    rows = np.array(session.suggestions)
    errors = np.linalg.norm(warp_points(rows[:, :2], turn @ H) - rows[:, 2:4], axis=1)
    assert errors.max() < 5.0


def test_the_live_overlay_follows_the_landmark_fit(opened, tmp_path):
    from matchers.geometry import warp_points

    session, store, pair = opened
    _, _, H = write_pair(tmp_path, 640, 480)  # the fixture's pair again: the same H
    points0 = np.array([[100.0, 100.0], [500.0, 120.0], [300.0, 380.0]])
    points1 = warp_points(points0, H)
    for (x0, y0), (x1, y1) in zip(points0[:2], points1[:2], strict=True):
        store.add(pair, x0, y0, x1, y1, "a")
    assert session.display(store)[3] is None  # two landmarks: no affine yet
    store.add(pair, *points0[2], *points1[2], "a")
    overlay = session.display(store)[3].astype(float)
    fixed = np.asarray(
        Image.fromarray(session.rgb[1]).resize(overlay.shape[1::-1], Image.BILINEAR), float
    )
    inside = overlay.sum(axis=2) > fixed.sum(axis=2) * 0.4  # where image 0 reaches
    assert overlay.shape == (480, 640, 3) and inside.mean() > 0.8
    aligned = np.abs(overlay - fixed)[inside].mean()
    store.add(pair, 50, 400, 600, 30, "a")  # a wrong landmark drags the fit off
    off = np.abs(session.display(store)[3].astype(float) - fixed)[inside].mean()
    assert aligned < 0.5 * off, (aligned, off)


def test_window_level_changes_the_display_not_the_landmarks(opened):
    from annotate.viewport import window_level

    ramp = np.arange(256, dtype=np.uint8)[None]
    assert np.array_equal(window_level(ramp), ramp)  # the defaults leave it as it is
    narrow = window_level(ramp, level=50, window=100)
    assert narrow[0, 0] == 0 and narrow[0, 100] == 255 and abs(int(narrow[0, 50]) - 128) <= 1
    session, store, pair = opened
    store.add(pair, 100, 100, 120, 110, "a")
    before = session.display(store)
    session.set_contrast(0, 40, 60)
    after = session.display(store)
    assert not np.array_equal(before[0], after[0]) and np.array_equal(before[1], after[1])
    assert before[2] == after[2]  # the same landmarks


def test_accept_the_ticked_suggestions_and_reject_the_rest(opened):
    session, store, pair = opened
    with pytest.raises(StoreError, match="No suggestion"):
        session.accept_suggestions(store, "a", ["S1"])
    session.suggestions = [(10.0 * k, 20.0, 30.0, 40.0 + k, 0.9) for k in range(4)]
    message = session.accept_suggestions(store, "a", ["S1", "S3", "S4"])
    assert message == "Added 3 suggestions as landmarks (3 now); rejected 1."
    assert [m.x0 for m in store.landmarks(pair)] == [0.0, 20.0, 30.0] and not session.suggestions
