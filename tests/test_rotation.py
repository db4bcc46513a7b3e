"""The rotation search: points of a turned image map back exactly, and the turn whose fit
has the most inliers wins."""

from __future__ import annotations

import numpy as np
from helpers import textured_image
from hypothesis import given
from hypothesis import strategies as st

from matchers.base import Matcher
from matchers.geometry import EstimatorOptions
from matchers.rotation import (
    TURNS,
    match_maybe_turned,
    search_rotation,
    turn_image,
    unturn_matches,
    unturn_points,
)
from matchers.types import Matches


@given(st.integers(1, 9), st.integers(1, 9), st.sampled_from(TURNS))
def test_points_of_a_turned_image_map_back_to_the_same_pixels(height, width, turns):
    labels = np.arange(height * width).reshape(height, width)  # each pixel names itself
    turned = turn_image(labels, turns)
    rows, cols = np.indices(turned.shape)
    points = np.stack([cols.ravel(), rows.ravel()], axis=1)
    back = unturn_points(points, turns, width, height)
    expected = np.stack([labels.ravel() % width, labels.ravel() // width], axis=1)
    np.testing.assert_array_equal(back[np.argsort(turned.ravel())], expected)


def test_a_dense_warp_is_turned_back_onto_image_0s_grid():
    warp = np.random.default_rng(0).random((3, 5, 2)).astype(np.float32)
    turned = Matches(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), turn_image(warp, 1))
    np.testing.assert_array_equal(unturn_matches(turned, 1, 5, 3).warp, warp)


class UprightOnly(Matcher):
    """Finds the true matches only when image 0 looks exactly like image 1 (no rotation
    tolerance at all); otherwise pairs random points."""

    def _match(self, image0, image1):
        height, width = image0.shape[:2]
        grid = np.stack(np.meshgrid(np.arange(2, width, 5), np.arange(2, height, 5)), -1)
        grid = grid.reshape(-1, 2)
        if image0.shape == image1.shape and np.array_equal(image0, image1):
            return Matches(grid, grid, np.ones(len(grid)))
        rng = np.random.default_rng(width)
        points1 = rng.uniform(0, min(image1.shape[:2]) - 1, grid.shape)
        return Matches(grid, points1, np.ones(len(grid)))


def test_the_turn_that_matches_wins_and_its_points_are_in_image_0s_pixels():
    image0 = textured_image(40, 60, seed=1)
    image1 = turn_image(image0, 3)  # image 0 turned clockwise: turning it 3 more times fits
    matches, choice = search_rotation(
        UprightOnly(), image0, image1, EstimatorOptions(model="homography")
    )
    assert choice.turns == 3 and choice.degrees == 270
    assert choice.inliers[3] == len(matches) and max(choice.inliers[:3]) < len(matches) // 2
    x0, y0 = np.round(matches.kpts0).astype(int).T
    x1, y1 = np.round(matches.kpts1).astype(int).T
    np.testing.assert_array_equal(image0[y0, x0], image1[y1, x1])


class SameAnswer(Matcher):
    """The same grid matched to itself whatever the images: after turning back, every turn
    fits all of its matches exactly."""

    def _match(self, image0, image1):
        grid = np.stack(np.meshgrid(np.arange(4, 36, 6), np.arange(4, 36, 6)), -1).reshape(-1, 2)
        return Matches(grid, grid, np.ones(len(grid)))


def test_a_tie_keeps_the_upright_image():
    image = textured_image(40, 40, seed=2)
    matches, choice = search_rotation(SameAnswer(), image, image, EstimatorOptions())
    assert len(set(choice.inliers)) == 1 and choice.inliers[0] == len(matches)
    assert choice.turns == 0


def test_without_the_search_the_pair_is_matched_once_as_given():
    image0 = textured_image(40, 60, seed=1)
    image1 = turn_image(image0, 3)
    options = EstimatorOptions(model="homography")
    matches, choice = match_maybe_turned(UprightOnly(), image0, image1, options, False)
    assert choice is None
    np.testing.assert_array_equal(matches.kpts1, UprightOnly().match(image0, image1).kpts1)
    _, choice = match_maybe_turned(UprightOnly(), image0, image1, options, True)
    assert choice.turns == 3
