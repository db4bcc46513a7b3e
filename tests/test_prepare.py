"""The resize policy maps coordinates back to original pixels exactly."""

import cv2
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from matchers.prepare import resize_longest_edge, resize_to, target_size


def test_target_size_bounds_the_longest_edge_and_never_upsamples():
    assert target_size(4000, 3000, 1600) == (1600, 1200)
    assert target_size(300, 4000, 1000) == (75, 1000)
    assert target_size(640, 480, 1600) == (640, 480)
    assert target_size(640, 480, None) == (640, 480)


def test_peak_on_the_resized_copy_maps_back_to_the_original_peak():
    image = np.zeros((900, 1200), np.float32)
    x0, y0 = 731.0, 402.0
    ys, xs = np.mgrid[0:900, 0:1200]
    image[:] = np.exp(-((xs - x0) ** 2 + (ys - y0) ** 2) / (2 * 12.0**2))
    resized = resize_longest_edge(image, 400)
    assert resized.image.shape == (300, 400)
    small = resized.image
    y, x = np.unravel_index(np.argmax(small), small.shape)
    # Sub-pixel peak by a parabola through the neighbours.
    dx = (
        0.5
        * (small[y, x - 1] - small[y, x + 1])
        / (small[y, x - 1] - 2 * small[y, x] + small[y, x + 1])
    )
    dy = (
        0.5
        * (small[y - 1, x] - small[y + 1, x])
        / (small[y - 1, x] - 2 * small[y, x] + small[y + 1, x])
    )
    back = resized.to_original(np.array([[x + dx, y + dy]]))[0]
    assert np.hypot(back[0] - x0, back[1] - y0) < 0.3


def test_stretch_to_a_fixed_size_maps_each_axis():
    resized = resize_to(np.zeros((100, 200, 3), np.uint8), (50, 50))
    assert resized.scale == (0.25, 0.5)
    np.testing.assert_allclose(
        resized.to_original([[-0.5, -0.5], [49.5, 49.5]]), [[-0.5, -0.5], [199.5, 99.5]]
    )


@settings(max_examples=200, deadline=None)
@given(
    st.integers(2, 5000),
    st.integers(2, 5000),
    st.integers(16, 2048),
    st.lists(st.tuples(st.floats(-1, 5000), st.floats(-1, 5000)), min_size=1, max_size=10),
)
def test_to_original_inverts_to_resized(width, height, max_edge, points):
    resized = resize_longest_edge(np.zeros((1, 1), np.uint8), None)  # scale (1, 1)
    w, h = target_size(width, height, max_edge)
    assert max(w, h) <= max(max_edge, 1) or (w, h) == (width, height)
    resized = type(resized)(resized.image, (w / width, h / height))
    points = np.array(points, np.float32)
    np.testing.assert_allclose(
        resized.to_original(resized.to_resized(points)), points, rtol=1e-4, atol=1e-2
    )


def test_resize_uses_area_filter_when_shrinking():
    checker = (np.indices((64, 64)).sum(0) % 2 * 255).astype(np.uint8)
    small = resize_longest_edge(checker, 16).image
    np.testing.assert_allclose(small, cv2.resize(checker, (16, 16), interpolation=cv2.INTER_AREA))
    assert abs(float(small.mean()) - 127.5) < 1
