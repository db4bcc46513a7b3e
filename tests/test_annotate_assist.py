"""Annotation helpers: fitted and correlation-refined partners, leave-one-out QA,
spread suggestions and the comparison of two annotators."""

import numpy as np
import pytest
from helpers import textured_image

from annotate.assist import (
    compare_annotators,
    fit_transform,
    leave_one_out,
    outlier_flags,
    predict_partner,
    spread_suggestions,
)
from matchers.geometry import warp_image, warp_points
from matchers.types import Matches

H = np.array([[0.9, -0.15, 25.0], [0.12, 1.05, -8.0], [0, 0, 1]])  # an affine H_0to1


@pytest.mark.parametrize("model", ["similarity", "affine", "homography"])
def test_fit_transform_recovers_its_model_and_refuses_too_few(model):
    rng = np.random.default_rng(1)
    truth = {
        "similarity": np.array([[0.8, -0.3, 5], [0.3, 0.8, 9], [0, 0, 1]]),
        "affine": H,
        "homography": np.array([[1, 0.1, 3], [0.05, 0.9, 7], [1e-4, 2e-4, 1]]),
    }[model]
    points0 = rng.uniform(0, 300, (6, 2))
    fitted = fit_transform(points0, warp_points(points0, truth), model)
    np.testing.assert_allclose(fitted / fitted[2, 2], truth, rtol=1e-4, atol=1e-6)
    assert fit_transform(points0[:1], points0[:1], model) is None
    collinear = np.column_stack([np.arange(5.0), np.arange(5.0)])
    assert fit_transform(collinear, collinear, "affine") is None


def test_predicted_partner_is_refined_by_correlation():
    grey0 = textured_image(300, 400, seed=3)[..., 1].astype(np.float32)
    grey1 = warp_image(grey0, H, (400, 300))
    points0 = np.array([[60.0, 60], [300, 80], [120, 220], [320, 230]])
    biased = warp_points(points0, H) + [4.0, -3.0]  # careless landmarks: a 5 px bias
    query = np.array([200.0, 150.0])
    truth = warp_points(query[None], H)[0]
    fitted_only = warp_points(query[None], fit_transform(points0, biased, "affine"))[0]
    prediction = predict_partner(query, points0, biased, grey0, grey1, "affine")
    assert np.linalg.norm(fitted_only - truth) == pytest.approx(5.0, abs=0.1)
    assert prediction.refined and prediction.correlation > 0.8
    assert np.linalg.norm(np.array(prediction.point) - truth) < 0.5
    flat = np.zeros_like(grey1)  # nothing to correlate with: the fitted point stays
    unrefined = predict_partner(query, points0, biased, grey0, flat, "affine")
    assert not unrefined.refined and unrefined.point == pytest.approx(tuple(fitted_only))
    two = predict_partner(query, points0[:2], biased[:2], grey0, flat, "homography")
    assert two is not None  # fewer landmarks fall back to a similarity
    assert predict_partner(query, points0[:1], biased[:1], grey0, grey1) is None


def test_leave_one_out_flags_the_misplaced_landmark():
    rng = np.random.default_rng(2)
    points0 = rng.uniform(0, 500, (12, 2))
    points1 = warp_points(points0, H) + rng.normal(0, 0.5, (12, 2))
    points1[7] += [15.0, 0.0]
    residuals = leave_one_out(points0, points1, "affine")
    assert residuals[7] > 12 and np.delete(residuals, 7).max() < 6
    assert outlier_flags(residuals).tolist() == [i == 7 for i in range(12)]
    assert np.isnan(leave_one_out(points0[:3], points1[:3], "affine")).all()
    assert not outlier_flags(np.array([np.nan, 1.0])).any()


def test_suggestions_are_inliers_spread_away_from_existing_landmarks():
    rng = np.random.default_rng(4)
    kpts0 = rng.uniform(0, 400, (500, 2))
    matches = Matches(kpts0, warp_points(kpts0, H), rng.uniform(0.2, 1.0, 500))
    inliers = np.ones(500, bool)
    inliers[:100] = False
    existing = np.array([[200.0, 200.0]])
    rows = spread_suggestions(matches, inliers, 8, existing, min_distance=20)
    assert rows.shape == (8, 5)
    chosen = [int(np.argmin(np.linalg.norm(kpts0 - r[:2], axis=1))) for r in rows]
    assert min(chosen) >= 100  # only inliers
    spread = np.linalg.norm(rows[:, None, :2] - rows[None, :, :2], axis=2) + np.eye(8) * 1e9
    assert spread.min() > 60 and np.linalg.norm(rows[:, :2] - existing, axis=1).min() > 60
    assert len(spread_suggestions(matches, np.zeros(500, bool), 8)) == 0


def test_two_annotators_are_compared_landmark_by_landmark():
    first0 = np.array([[10.0, 10], [100, 100], [200, 50]])
    first1 = first0 + 5
    second0 = np.array([[11.0, 10], [101, 102], [400, 400]])
    second1 = second0 + 5 + [[0, 0], [3, 4], [0, 0]]
    agreement = compare_annotators(first0, first1, second0, second1, radius=10)
    assert (agreement.matched, agreement.only_first, agreement.only_second) == (2, 1, 1)
    np.testing.assert_allclose(agreement.distance0, [1.0, np.sqrt(5)])
    np.testing.assert_allclose(agreement.distance1, [1.0, np.hypot(4, 6)])
    assert compare_annotators(first0, first1, [], []).only_first == 3
