"""Metrics on hand-computed cases."""

import numpy as np
import pytest

from matchers.metrics import (
    aggregate_rtre,
    corner_error,
    exact_auc,
    image_corners,
    landmark_error,
    pose_error_deg,
    relative_tre,
    rotation_error_deg,
    success_rates,
    translation_error_deg,
)


def rotation_z(degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def test_auc_by_hand():
    # Recall steps (0,0), (1,1/3), (2,2/3), (3,1), flat to 5: area 3.5 -> 0.7.
    # Up to 2: (0,0), (1,1/3), held at 1/3 to 2: area 0.5 -> 0.25.
    aucs = exact_auc([3.0, 1.0, 2.0], thresholds=(5, 2))
    assert aucs[5] == pytest.approx(0.7)
    assert aucs[2] == pytest.approx(0.25)


def test_auc_counts_failures_as_misses():
    assert exact_auc([1.0, np.inf], thresholds=(5,))[5] == pytest.approx(0.45)
    assert exact_auc([np.inf, np.inf])[20] == 0.0


def test_success_rates_are_strict():
    rates = success_rates([1.0, 6.0, 12.0, np.inf, 5.0])
    assert rates == {5: pytest.approx(0.2), 10: pytest.approx(0.6), 20: pytest.approx(0.8)}


def test_corner_error_of_a_translation():
    shifted = np.array([[1, 0, 3], [0, 1, 4], [0, 0, 1]], float)
    assert corner_error(shifted, np.eye(3), 640, 480) == pytest.approx(5.0)
    assert corner_error(None, np.eye(3), 640, 480) == np.inf


def test_corner_error_uses_the_papers_corners():
    np.testing.assert_array_equal(image_corners(4, 3), [[0, 0], [0, 3], [4, 0], [4, 3]])
    # A scale about the origin moves (w, h) by (w, h) and (0, h) by h, (w, 0) by w.
    assert corner_error(np.diag([2.0, 2.0, 1.0]), np.eye(3), 4, 3) == pytest.approx(
        (0 + 3 + 4 + 5) / 4
    )


def test_landmark_error_by_hand():
    points0 = np.array([[0.0, 0.0], [10.0, 0.0]])
    points1 = np.array([[0.0, 3.0], [14.0, 3.0]])  # errors 3 and 5 under identity
    assert landmark_error(np.eye(3), points0, points1) == pytest.approx(4.0)
    assert landmark_error(None, points0, points1) == np.inf


def test_rtre_per_pair_and_aggregated():
    pair_a = relative_tre(np.array([3.0, 4.0, 8.0]), diagonal1=10.0)
    assert pair_a == {"mean": pytest.approx(0.5), "median": pytest.approx(0.4)}
    pair_b = relative_tre(np.array([1.0, 1.0]), diagonal1=10.0)
    summary = aggregate_rtre([pair_a, pair_b, {"mean": 0.2, "median": 0.2}])
    assert summary["average_of_mean"] == pytest.approx((0.5 + 0.1 + 0.2) / 3)
    assert summary["median_of_mean"] == pytest.approx(0.2)
    assert summary["median_of_median"] == pytest.approx(0.2)


def test_pose_errors():
    assert rotation_error_deg(rotation_z(10), np.eye(3)) == pytest.approx(10.0)
    assert translation_error_deg([1, 0, 0], [-2, 0, 0]) == pytest.approx(0.0)  # sign-agnostic
    assert translation_error_deg([1, 0, 0], [0, 1, 0]) == pytest.approx(90.0)
    assert pose_error_deg(rotation_z(3), [1, 1, 0], np.eye(3), [1, 0, 0]) == pytest.approx(45.0)
    assert pose_error_deg(None, None, np.eye(3), [1, 0, 0]) == np.inf
