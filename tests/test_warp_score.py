"""The warp score (matchers/warp_score.py) on synthetic cross-modal pairs of a real image:
the true warp scores highest, near misses and wrong warps lower, whatever the warp's kind."""

import cv2
import numpy as np
import pytest
from test_global_align import grey0, make_image1, similarity  # noqa: F401 (fixture)

from matchers.global_align import global_alignment
from matchers.warp_score import warp_score


def test_the_true_warp_outscores_near_misses(grey0):  # noqa: F811
    H = similarity(35.0, 1.2, (8, -5), grey0.shape)
    grey1 = make_image1(grey0, H, "folded")
    true = warp_score(grey0, grey1, H)
    shifted = H.copy()
    shifted[:2, 2] += (12, 0)
    turned = similarity(50.0, 1.2, (8, -5), grey0.shape)
    assert true > 0.3
    assert true > 1.5 * warp_score(grey0, grey1, shifted)
    assert true > 2 * warp_score(grey0, grey1, turned)


def test_scores_a_homography_and_agrees_with_the_search_on_a_similarity(grey0):  # noqa: F811
    H = similarity(-20.0, 0.9, (0, 0), grey0.shape)
    H[2, :2] = (2e-4, -1e-4)  # a perspective warp
    grey1 = cv2.warpPerspective(1.0 - grey0, H, (grey0.shape[1], grey0.shape[0]))
    affine_only = H.copy()
    affine_only[2, :2] = 0
    assert warp_score(grey0, grey1, H) > 1.2 * warp_score(grey0, grey1, affine_only)
    S = similarity(60.0, 1.1, (5, 5), grey0.shape)
    grey1 = make_image1(grey0, S, "inverted")
    best = global_alignment(grey0, grey1, k=1)[0]
    found, true = warp_score(grey0, grey1, best.matrix), warp_score(grey0, grey1, S)
    assert found == pytest.approx(true, abs=0.03)


def test_unrelated_images_and_degenerate_warps_score_low(grey0):  # noqa: F811
    noise = np.random.default_rng(2).random(grey0.shape, dtype=np.float32)
    assert abs(warp_score(grey0, noise, np.eye(3))) < 0.1
    assert warp_score(grey0, grey0, np.zeros((3, 3))) == 0.0
    assert warp_score(grey0, grey0, np.full((3, 3), np.nan)) == 0.0
    off_frame = similarity(0.0, 1.0, (5000, 0), grey0.shape)
    assert warp_score(grey0, grey0, off_frame) == 0.0
