"""Non-rigid registration: the B-spline field beats the affine on an elastic warp, is
consistent between points and images, and leaves the affine alone without support."""

import numpy as np

from matchers.deformation import BSplineField, BSplineOptions, register_nonrigid
from matchers.geometry import warp_points

W, H = 600, 400


def elastic(points):
    x, y = points[:, 0], points[:, 1]
    return np.column_stack([1.05 * x + 10 + 8 * np.sin(y / 60), 0.97 * y - 5 + 6 * np.cos(x / 80)])


def test_bspline_registration_recovers_an_elastic_deformation():
    rng = np.random.default_rng(0)
    kpts0 = rng.uniform([0, 0], [W, H], (800, 2))
    kpts1 = elastic(kpts0) + rng.normal(0, 0.5, (800, 2))
    kpts1[:80] = rng.uniform([0, 0], [W, H], (80, 2))  # 10 % outliers
    registration = register_nonrigid(kpts0, kpts1, (W, H), (W, H))
    landmarks = rng.uniform([50, 50], [W - 50, H - 50], (60, 2))
    truth = elastic(landmarks)
    affine_error = np.linalg.norm(warp_points(landmarks, registration.affine) - truth, axis=1)
    error = np.linalg.norm(registration.transform_points(landmarks) - truth, axis=1)
    assert affine_error.mean() > 4 and error.mean() < 1.0


def test_the_warped_image_follows_the_backward_field():
    rng = np.random.default_rng(1)
    kpts0 = rng.uniform([0, 0], [W, H], (600, 2))
    registration = register_nonrigid(kpts0, elastic(kpts0), (W, H), (W, H))
    image0 = np.zeros((H, W), np.float32)
    image0[195:206, 295:306] = 1.0  # a square at (300, 200) in image 0
    warped = registration.warp_image(image0, (W, H))
    ys, xs = np.nonzero(warped > 0.5)
    centre = np.array([xs.mean(), ys.mean()])
    assert np.linalg.norm(centre - elastic(np.array([[300.0, 200.0]]))[0]) < 1.0


def test_dense_field_equals_the_pointwise_field():
    coefficients = np.random.default_rng(2).normal(0, 3, (*BSplineField.grid_shape((W, H), 64), 2))
    field = BSplineField((W, H), 64.0, coefficients)
    pixels = np.array([[0, 0], [599, 399], [123, 77], [64, 128]])
    dense = field.dense((W, H))
    np.testing.assert_allclose(
        dense[pixels[:, 1], pixels[:, 0]], field(pixels.astype(float)), atol=1e-12
    )


def test_without_support_the_affine_is_kept_and_a_failed_fit_gives_none():
    rng = np.random.default_rng(3)
    kpts0 = rng.uniform([0, 0], [W, H], (20, 2))
    registration = register_nonrigid(
        kpts0, elastic(kpts0), (W, H), (W, H), options=BSplineOptions(min_matches=30)
    )
    assert registration.forward is None and "matches near the affine" in registration.reason
    np.testing.assert_allclose(
        registration.transform_points(kpts0), warp_points(kpts0, registration.affine)
    )
    assert register_nonrigid(kpts0[:2], kpts0[:2], (W, H), (W, H)) is None


def test_a_deformation_fitted_to_noise_alone_is_rejected_by_cross_validation():
    rng = np.random.default_rng(4)
    kpts0 = rng.uniform([0, 0], [W, H], (60, 2))
    H_0to1 = np.array([[1.02, 0.05, 7.0], [-0.03, 0.98, -4.0], [0, 0, 1]])
    kpts1 = warp_points(kpts0, H_0to1) + rng.normal(0, 0.7, (60, 2))  # affine + noise only
    registration = register_nonrigid(kpts0, kpts1, (W, H), (W, H))
    assert registration.forward is None and "held-out" in registration.reason
