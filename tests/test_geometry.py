"""Geometry with known transforms, failure as a result, property tests of warps."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from matchers.geometry import (
    MODELS,
    SUPPORTED_METHODS,
    EstimatorOptions,
    fundamental_from_essential,
    relative_pose,
    symmetric_epipolar_distance,
    warp_image,
    warp_points,
)
from matchers.metrics import rotation_error_deg, translation_error_deg

RNG = np.random.default_rng(42)


def similarity(angle_deg, scale, tx, ty):
    a = np.radians(angle_deg)
    return np.array(
        [
            [scale * np.cos(a), -scale * np.sin(a), tx],
            [scale * np.sin(a), scale * np.cos(a), ty],
            [0, 0, 1],
        ]
    )


TRANSFORMS = {
    "similarity": similarity(20, 1.3, 15, -7),
    "affine": np.array([[1.1, 0.2, 5.0], [-0.1, 0.9, 12.0], [0, 0, 1]]),
    "homography": np.array([[0.9, 0.1, 10.0], [-0.05, 1.05, 4.0], [3e-4, -2e-4, 1.0]]),
}


def with_outliers(H, count=200, outlier_fraction=0.3, noise=0.3):
    points0 = RNG.uniform(0, 500, (count, 2))
    points1 = warp_points(points0, H) + RNG.normal(0, noise, (count, 2))
    outliers = RNG.random(count) < outlier_fraction
    points1[outliers] = RNG.uniform(0, 500, (outliers.sum(), 2))
    return points0, points1, ~outliers


@pytest.mark.parametrize(
    "model,method",
    [(model, method) for model in TRANSFORMS for method in SUPPORTED_METHODS[model]],
)
def test_planar_models_recover_known_transform(model, method):
    H = TRANSFORMS[model]
    points0, points1, truth = with_outliers(H, outlier_fraction=0.2 if method == "lmeds" else 0.3)
    result = EstimatorOptions(model, method, threshold=2.0).fit(points0, points1)
    assert result.success and result.reason == ""
    grid = np.array([[0, 0], [500, 0], [0, 500], [500, 500]], float)
    assert np.abs(warp_points(grid, result.matrix) - warp_points(grid, H)).max() < 1.5
    assert (result.inliers == truth).mean() > 0.97
    if model != "homography":
        np.testing.assert_allclose(result.matrix[2], [0, 0, 1])


@pytest.mark.parametrize("model", list(TRANSFORMS))
def test_chance_inliers_separate_a_true_fit_from_random_matches(model):
    options = EstimatorOptions(model)
    points0, points1, truth = with_outliers(TRANSFORMS[model], outlier_fraction=0.9)
    fit = options.fit(points0, points1)
    chance = options.chance_inliers(points0, points1)
    assert fit.num_inliers >= truth.sum() - 2 and fit.num_inliers > 2 * chance
    assert chance == options.chance_inliers(points0, points1)  # seeded
    random1 = RNG.uniform(0, 500, points1.shape)
    lucky = options.fit(points0, random1).num_inliers
    assert 0 < lucky < 2 * options.chance_inliers(points0, random1)


def test_unsupported_method_is_a_programming_error():
    with pytest.raises(ValueError, match="supports"):
        EstimatorOptions("similarity", "magsac").fit(np.zeros((10, 2)), np.zeros((10, 2)))
    with pytest.raises(ValueError, match="unknown model"):
        EstimatorOptions("rigid3d").fit(np.zeros((10, 2)), np.zeros((10, 2)))


@pytest.mark.parametrize("model", MODELS)
def test_too_few_matches_is_a_result_not_an_exception(model):
    result = EstimatorOptions(model).fit(
        np.zeros((1, 2)), np.zeros((1, 2)), K0=np.eye(3), K1=np.eye(3)
    )
    assert not result.success and result.matrix is None
    assert "needs at least" in result.reason
    assert result.inliers.shape == (1,) and not result.inliers.any()
    empty = EstimatorOptions(model).fit(np.zeros((0, 2)), np.zeros((0, 2)))
    assert not empty.success and empty.inliers.shape == (0,)


@pytest.mark.parametrize("model", ["affine", "homography", "fundamental"])
def test_degenerate_input_does_not_raise(model):
    same = np.tile([[5.0, 5.0]], (20, 1))
    result = EstimatorOptions(model).fit(same, same)
    assert not result.success and result.reason
    nan = EstimatorOptions(model).fit(np.full((20, 2), np.nan), same)
    assert not nan.success and "non-finite" in nan.reason


def two_views(count=300):
    """Random 3D points seen by two cameras; returns pixels, K, R, t (X1 = R X0 + t)."""
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    points = RNG.uniform([-2, -2, 4], [2, 2, 8], (count, 3))
    angle = np.radians(8)
    R = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    t = np.array([-1.0, 0.1, 0.2])
    project = lambda X: (X @ K.T)[:, :2] / X[:, 2:]  # noqa: E731
    return project(points), project(points @ R.T + t), K, R, t


def test_fundamental_matrix_explains_inliers():
    pixels0, pixels1, *_ = two_views()
    pixels1 = pixels1 + RNG.normal(0, 0.3, pixels1.shape)
    pixels1[:60] = RNG.uniform(0, 640, (60, 2))
    result = EstimatorOptions("fundamental", "magsac", threshold=1.0).fit(pixels0, pixels1)
    assert result.success
    assert np.median(symmetric_epipolar_distance(pixels0[60:], pixels1[60:], result.matrix)) < 0.5
    assert result.inliers[60:].mean() > 0.95 and result.inliers[:60].mean() < 0.2


def test_essential_matrix_and_relative_pose():
    pixels0, pixels1, K, R, t = two_views()
    pixels1 = pixels1 + RNG.normal(0, 0.3, pixels1.shape)
    result = EstimatorOptions("essential", "ransac", threshold=1.0).fit(
        pixels0, pixels1, K0=K, K1=K
    )
    assert result.success
    R_est, t_est, cheiral = relative_pose(result.matrix, pixels0, pixels1, K, K, result.inliers)
    assert rotation_error_deg(R_est, R) < 0.5
    assert translation_error_deg(t_est, t) < 2.0
    assert cheiral.mean() > 0.9
    F = fundamental_from_essential(result.matrix, K, K)
    assert np.median(symmetric_epipolar_distance(pixels0, pixels1, F)) < 0.5


def test_essential_without_intrinsics_fails_cleanly():
    result = EstimatorOptions("essential").fit(RNG.random((10, 2)), RNG.random((10, 2)))
    assert not result.success and "intrinsics" in result.reason


def test_warp_image_moves_content_by_the_transform():
    image = np.zeros((40, 50), np.uint8)
    image[10, 20] = 255
    warped = warp_image(image, similarity(0, 1, 7, 3), (60, 45))
    assert warped.shape == (45, 60)
    assert np.unravel_index(np.argmax(warped), warped.shape) == (13, 27)


def test_points_at_infinity_are_inf():
    H = np.array([[1, 0, 0], [0, 1, 0], [1, 0, 0]], float)
    assert np.isinf(warp_points([[0.0, 5.0]], H)).all()


well_conditioned = st.tuples(
    st.floats(-180, 180),
    st.floats(0.3, 3),
    st.floats(-200, 200),
    st.floats(-200, 200),
    st.floats(-0.3, 0.3),
    st.floats(-1e-3, 1e-3),
    st.floats(-1e-3, 1e-3),
)


def homography_from(params):
    angle, scale, tx, ty, shear, px, py = params
    H = similarity(angle, scale, tx, ty) @ np.array([[1, shear, 0], [0, 1, 0], [0, 0, 1]])
    H[2, :2] = [px, py]
    return H


@settings(max_examples=200, deadline=None)
@given(
    well_conditioned,
    st.lists(st.tuples(st.floats(0, 300), st.floats(0, 300)), min_size=1, max_size=20),
)
def test_warp_then_inverse_returns_the_points(params, points):
    H = homography_from(params)
    points = np.array(points)
    there = warp_points(points, H)
    if not np.isfinite(there).all() or np.abs(there).max() > 1e6:
        return  # a point near the horizon; nothing to invert
    np.testing.assert_allclose(
        warp_points(there, np.linalg.inv(H)), points, atol=1e-5 * (1 + np.abs(there).max())
    )


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.floats(-3, 3), min_size=6, max_size=6),
    st.lists(st.tuples(st.floats(-500, 500), st.floats(-500, 500)), min_size=1, max_size=10),
)
def test_affine_is_a_homography_with_last_row_001(values, points):
    affine = np.array(values).reshape(2, 3)
    np.testing.assert_allclose(
        warp_points(points, affine), warp_points(points, np.vstack([affine, [0, 0, 1]]))
    )
    np.testing.assert_allclose(
        warp_points(points, affine), np.array(points) @ affine[:, :2].T + affine[:, 2], atol=1e-9
    )


@settings(max_examples=50, deadline=None)
@given(well_conditioned)
def test_estimate_recovers_any_exact_homography(params):
    H = homography_from(params)
    grid = np.stack(np.meshgrid(np.linspace(0, 300, 6), np.linspace(0, 300, 6)), -1).reshape(-1, 2)
    target = warp_points(grid, H)
    if not np.isfinite(target).all() or np.abs(target).max() > 1e5:
        return
    result = EstimatorOptions("homography", threshold=1.0).fit(grid, target)
    assert result.success and result.inliers.all()
    np.testing.assert_allclose(
        warp_points(grid, result.matrix), target, atol=1e-3 * (1 + np.abs(target).max())
    )


@settings(max_examples=100, deadline=None)
@given(
    st.floats(-179, 179),
    st.floats(0.2, 5),
    st.floats(0.2, 5),
    st.floats(-1, 1),
    st.tuples(st.floats(-500, 500), st.floats(-500, 500)),
)
def test_decompose_planar_recovers_rotation_scales_shear_translation(angle, sx, sy, shear, t):
    from matchers.geometry import decompose_planar

    c, s = np.cos(np.radians(angle)), np.sin(np.radians(angle))
    linear = np.array([[c, -s], [s, c]]) @ np.array([[sx, shear * sx], [0, sy]])
    H = np.vstack([np.hstack([linear, np.array(t)[:, None]]), [0, 0, 1]])
    parts = decompose_planar(3.0 * H)  # any scale of a homography: normalised first
    assert parts.rotation_deg == pytest.approx(angle, abs=1e-6)
    assert (parts.scale_x, parts.scale_y, parts.shear) == pytest.approx((sx, sy, shear), abs=1e-9)
    assert parts.translation == pytest.approx(t) and parts.perspective == (0.0, 0.0)


def test_decompose_planar_of_a_known_similarity_and_a_reflection():
    from matchers.geometry import decompose_planar

    parts = decompose_planar(np.array([[0.0, -2.0, 5.0], [2.0, 0.0, -1.0]]))  # 90°, x2
    assert parts.rotation_deg == pytest.approx(90) and parts.shear == pytest.approx(0)
    assert (parts.scale_x, parts.scale_y) == pytest.approx((2, 2))
    assert parts.translation == pytest.approx((5, -1))
    assert decompose_planar(np.diag([1.0, -1.0, 1.0])).scale_y == pytest.approx(-1)
