"""Wheel zoom and drag pan of the Annotate views without a browser: the image point under
the pointer stays put, the view keeps its size, a pan follows the drag and stops at the
image's edges, the zoom stays in its range, and the page's commands reach the session."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from annotate.session import ZOOM_RANGE, AnnotateSession
from annotate.store import StoreError
from annotate.viewport import Viewport, render_view
from app.annotate_gestures import WHEEL_FACTOR, apply_gesture


def session_of(width: int = 640, height: int = 480) -> AnnotateSession:
    """A session showing a blank pair of ``width`` x ``height`` (no store needed)."""
    session = AnnotateSession(pair_id=1)
    session.rgb = (np.zeros((height, width, 3), np.uint8),) * 2
    return session


@settings(max_examples=60, deadline=None)
@given(
    size=st.tuples(st.integers(50, 3000), st.integers(50, 3000)),
    factors=st.lists(st.floats(0.3, 4.0), min_size=1, max_size=6),
    fx=st.floats(0.05, 0.95),
    fy=st.floats(0.05, 0.95),
)
def test_the_point_under_the_pointer_stays_put(size, factors, fx, fy):
    session = session_of(*size)
    for factor in factors:
        before = session.viewport(0)
        point = np.array(before.at_fraction(fx, fy))
        session.zoom_at(0, factor, fx, fy)
        after = session.viewport(0)
        crop = np.array([after.width, after.height])
        start = np.array([after.left, after.top])
        # where the point now is, as a fraction of the view: where the pointer is, unless
        # the view had to stop at an edge of the image
        shown = (point + 0.5 - start) / crop
        at_edge = (start == 0) | (start + crop == np.array(size))
        # exact when magnified; a shrunk view's crop is integer-aligned: half a pixel
        tolerance = 1e-9 if after.magnified else 0.5 / crop + 1e-9
        assert np.all(at_edge | (np.abs(shown - (fx, fy)) <= tolerance))
        assert ZOOM_RANGE[0] <= session.zoom[0] <= ZOOM_RANGE[1]
        assert after.display_size == before.display_size  # the page does not move


def test_a_wheel_notch_zooms_about_the_pointer_and_a_click_there_hits_the_same_point():
    session = session_of()
    message = session.zoom_at(0, WHEEL_FACTOR, 0.25, 0.75)  # pixel (160, 360) of 640x480
    assert session.zoom[0] == 1.25
    view = session.viewport(0)
    assert (view.width, view.height) == (512, 384)
    assert (view.left, view.top) == (32, 72)  # 160 - 0.25 * 512, 360 - 0.75 * 384
    assert message == "Image 0 zoomed 1.25x at the pointer; showing x 32.0-544.0, y 72.0-456.0."
    u, v = 0.25 * view.display_size[0] - 0.5, 0.75 * view.display_size[1] - 0.5
    np.testing.assert_allclose(view.to_image(u, v), (159.5, 359.5))
    assert session.viewport(1) == Viewport.around((640, 480), 1, None)  # the other untouched


def test_zoom_stops_at_the_sliders_range():
    session = session_of()
    for _ in range(30):
        session.zoom_at(1, WHEEL_FACTOR, 0.5, 0.5)
    assert session.zoom[1] == ZOOM_RANGE[1]
    assert session.viewport(1).width == 40  # 640 / 16
    for _ in range(30):
        session.zoom_at(1, 1 / WHEEL_FACTOR, 0.9, 0.1)
    assert session.zoom[1] == ZOOM_RANGE[0]
    view = session.viewport(1)
    assert (view.left, view.top, view.width, view.height) == (0, 0, 640, 480)


def test_a_pan_follows_the_drag_and_stops_at_the_edges():
    session = session_of()
    session.zoom_to(0, 4)  # a 160 x 120 crop, centred
    assert (session.viewport(0).left, session.viewport(0).top) == (240, 180)
    message = session.pan(0, 0.25, -0.5)  # dragged right a quarter, up a half
    view = session.viewport(0)
    assert (view.left, view.top) == (200, 240)  # the image came along with the pointer
    assert message == "Image 0 panned; showing x 200.0-360.0, y 240.0-360.0."
    session.pan(0, 10, 10)
    assert (session.viewport(0).left, session.viewport(0).top) == (0, 0)
    session.pan(0, 0.5, 0)  # the clamped centre was kept: no dead zone after the edge
    assert session.viewport(0).left == 0
    session.pan(0, -0.25, 0)
    assert session.viewport(0).left == 40
    session.pan(0, -100, -100)
    view = session.viewport(0)
    assert (view.left + view.width, view.top + view.height) == (640, 480)
    session.zoom_to(1, 1)
    session.pan(1, 0.3, 0.3)  # nothing to pan at zoom 1
    assert (session.viewport(1).left, session.viewport(1).top) == (0, 0)


def test_the_pages_commands_drive_the_session():
    session = session_of()
    zoom = json.dumps({"which": 1, "kind": "zoom", "steps": 2, "fx": 0.5, "fy": 0.5, "sent": 1})
    assert "zoomed 1.56x" in apply_gesture(session, zoom)  # 1.25 ** 2, to the slider's step
    assert session.zoom == [1.0, 1.56]
    pan = json.dumps({"which": 1, "kind": "pan", "dx": -0.1, "dy": 0, "sent": 2})
    left = session.viewport(1).left
    apply_gesture(session, pan)
    assert session.viewport(1).left == left + round(0.1 * session.viewport(1).width)
    with pytest.raises(ValueError, match="no view 2"):
        apply_gesture(session, json.dumps({"which": 2, "kind": "pan", "dx": 0, "dy": 0}))
    with pytest.raises(StoreError, match="Open or add an image pair"):
        apply_gesture(AnnotateSession(), zoom)


@pytest.mark.parametrize("zoom, centre", [(1, None), (3.3, (101.3, 77.8)), (16, (639.0, 0.2))])
def test_a_magnified_view_shows_the_pixel_at_each_view_pixels_centre(zoom, centre):
    image = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    viewport = Viewport.around((640, 480), zoom, centre)
    assert viewport.magnified
    view = render_view(image, viewport, [])
    assert view.shape[1::-1] == viewport.display_size
    v, u = np.mgrid[: view.shape[0], : view.shape[1]]
    x, y = viewport.to_image(u, v)  # the original pixel each view pixel's centre falls in
    shown = image[
        np.clip(np.round(y), 0, 479).astype(int), np.clip(np.round(x), 0, 639).astype(int)
    ]
    assert (view == shown).all(axis=2).mean() > 0.995  # rounding ties aside


def test_a_shrunk_view_is_an_integer_aligned_crop():
    viewport = Viewport.around((4000, 3000), 2, (1234.4, 987.6))
    assert not viewport.magnified
    assert (viewport.left, viewport.top) == (234, 238)  # 1234.4 - 1000, 987.6 - 750
