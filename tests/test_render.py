"""Rendering: pure arrays in, RGB out, drawn where the coordinates say."""

import numpy as np
import pytest

from matchers import render


def test_draw_matches_places_points_in_canvas_coordinates():
    image0 = np.zeros((100, 200, 3), np.uint8)
    image1 = np.zeros((50, 80), np.uint8)  # grey, half height: scaled up to 100
    canvas = render.draw_matches(
        image0, image1, [[20.0, 30.0]], [[10.0, 20.0]], np.array([[255, 0, 0]], np.uint8), radius=1
    )
    assert canvas.shape == (100, 200 + 8 + 160, 3) and canvas.dtype == np.uint8
    assert tuple(canvas[30, 20]) == (255, 0, 0)
    # image-1 point (10, 20) -> 2x scale about pixel centres -> (20.5, 40.5) + offset 208
    assert tuple(canvas[40, 228]) == (255, 0, 0) or tuple(canvas[41, 229]) == (255, 0, 0)


def test_draw_matches_downscales_tall_images():
    tall = np.zeros((2000, 500, 3), np.uint8)
    canvas = render.draw_matches(
        tall, tall, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 3), np.uint8), max_height=500
    )
    assert canvas.shape[0] == 500


def test_confidence_colours_follow_viridis_ends():
    colours = render.confidence_colors(np.array([0.0, 1.0]))
    assert colours.shape == (2, 3) and colours.dtype == np.uint8
    assert colours[0, 2] > colours[0, 1]  # low: purple-blue
    assert colours[1, 0] > 200 and colours[1, 1] > 200  # high: yellow


def test_error_colours_green_under_threshold():
    colours = render.error_colors(np.array([1.0, 5.0]), threshold=3.0)
    assert tuple(colours[0]) == render.INLIER_RGB and tuple(colours[1]) == render.OUTLIER_RGB


def test_legends_have_the_canvas_width():
    canvas = np.zeros((100, 400, 3), np.uint8)
    bar = render.with_legend(canvas, render.legend_colorbar(400, "confidence"))
    assert bar.shape == (140, 400, 3)
    assert len(np.unique(bar[100 + 16, 120:340].reshape(-1, 3), axis=0)) > 50  # a gradient
    swatches = render.legend_swatches(400, [(render.INLIER_RGB, "inlier")])
    assert (swatches == render.INLIER_RGB).all(axis=2).any()


A = np.full((20, 30, 3), 200, np.uint8)
B = np.full((20, 30), 50, np.uint8)


def test_blend():
    assert (render.blend(A, B, alpha=0.25) == round(0.25 * 200 + 0.75 * 50)).all()


def test_checkerboard_alternates_tiles():
    board = render.checkerboard(A, B, tile=10)
    assert board[0, 0, 0] == 200 and board[0, 10, 0] == 50 and board[10, 10, 0] == 200


def test_difference_is_zero_for_identical_and_stretched_otherwise():
    assert render.difference(A, A).max() == 0
    assert render.difference(A, B).max() == 255


def test_false_colour_channels():
    fused = render.false_colour(A, B)
    assert tuple(fused[0, 0]) == (200, 50, 200)


def test_edge_overlay_marks_edges_of_image0():
    square = np.zeros((40, 40, 3), np.uint8)
    square[10:30, 10:30] = 255
    overlay = render.edge_overlay(square, np.zeros((40, 40), np.uint8))
    marked = (overlay == (255, 0, 255)).all(axis=2)
    assert marked[10, 15] or marked[9, 15]
    assert not marked[20, 20]


def test_fuse_dispatches_and_rejects_unknown_modes():
    np.testing.assert_array_equal(
        render.fuse("checkerboard", A, B, tile=5), render.checkerboard(A, B, 5)
    )
    with pytest.raises(ValueError, match="unknown fusion mode"):
        render.fuse("sparkles", A, B)


def test_the_caption_is_drawn_bottom_left_clear_of_a_viewer_label():
    black = np.zeros((200, 200, 3), np.uint8)
    canvas = render.draw_matches(
        black, black, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 3), np.uint8), text="42"
    )
    assert canvas[:60, :100].max() == 0  # where Gradio lays its label chip
    assert canvas[-40:, :100].max() > 200  # white text, anti-aliased


def test_drawn_subset_is_fixed_sorted_and_bounded():
    assert list(render.drawn_subset(5, 10)) == [0, 1, 2, 3, 4]
    assert list(render.drawn_subset(5, None)) == [0, 1, 2, 3, 4]
    chosen = render.drawn_subset(2000, 200)
    assert len(chosen) == len(set(chosen)) == 200 and (np.diff(chosen) > 0).all()
    assert np.array_equal(chosen, render.drawn_subset(2000, 200))
    assert chosen.max() > 1500 and chosen.min() < 500  # spread over all, not the first ones
