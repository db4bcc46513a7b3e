"""The paper's evaluation metrics (MatchAnything, He et al. 2025; its evaluate_datasets.py).

A failed estimate gives an infinite error: it counts as a failure at every threshold.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .geometry import as_3x3, warp_points

THRESHOLDS = (5, 10, 20)  # pixels for corner and landmark errors, degrees for pose


def image_corners(width: float, height: float) -> np.ndarray:
    """The four corners the paper's protocol warps: (0,0), (0,h), (w,0), (w,h)."""
    return np.array([[0, 0], [0, height], [width, 0], [width, height]], np.float64)


def corner_error(
    H_est: np.ndarray | None, H_gt: np.ndarray, width0: float, height0: float
) -> float:
    """Mean distance of image 0's corners mapped by the estimate vs the ground truth."""
    if H_est is None:
        return float("inf")
    corners = image_corners(width0, height0)
    distances = np.linalg.norm(warp_points(corners, H_est) - warp_points(corners, H_gt), axis=1)
    return _finite_mean(distances)


def transfer_errors(
    H_est: np.ndarray | None, points0: np.ndarray, points1: np.ndarray
) -> np.ndarray:
    """(N,) distances between image-1 landmarks and image-0 landmarks mapped by the estimate."""
    points1 = np.asarray(points1, np.float64).reshape(-1, 2)
    if H_est is None:
        return np.full(len(points1), np.inf)
    return np.linalg.norm(warp_points(points0, as_3x3(H_est)) - points1, axis=1)


def landmark_error(H_est: np.ndarray | None, points0: np.ndarray, points1: np.ndarray) -> float:
    """Mean transfer error at ground-truth landmarks (the paper's "gt_match" mode)."""
    return _finite_mean(transfer_errors(H_est, points0, points1))


def relative_tre(errors: np.ndarray, diagonal1: float) -> dict[str, float]:
    """ANHIR rTRE of one pair: landmark errors over the target image diagonal.

    Returns:
        {"mean": average rTRE, "median": median rTRE}.
    """
    rtre = np.asarray(errors, np.float64) / float(diagonal1)
    return {"mean": _finite_mean(rtre), "median": float(np.median(rtre)) if len(rtre) else np.inf}


def aggregate_rtre(per_pair: Sequence[dict[str, float]]) -> dict[str, float]:
    """ANHIR aggregation: average and median over pairs of the per-pair mean and median."""
    means = np.array([pair["mean"] for pair in per_pair], np.float64)
    medians = np.array([pair["median"] for pair in per_pair], np.float64)
    return {
        "average_of_mean": float(np.mean(means)),
        "median_of_mean": float(np.median(means)),
        "average_of_median": float(np.mean(medians)),
        "median_of_median": float(np.median(medians)),
    }


def rotation_error_deg(R_est: np.ndarray, R_gt: np.ndarray) -> float:
    """Angle of R_est^T R_gt in degrees."""
    cosine = (np.trace(np.asarray(R_est).T @ np.asarray(R_gt)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))


def translation_error_deg(t_est: np.ndarray, t_gt: np.ndarray) -> float:
    """Angle between translation directions in degrees, sign-agnostic (min(a, 180 - a))."""
    t_est, t_gt = np.ravel(t_est).astype(np.float64), np.ravel(t_gt).astype(np.float64)
    norms = np.linalg.norm(t_est) * np.linalg.norm(t_gt)
    if norms < 1e-12:
        return float("inf")
    angle = np.degrees(np.arccos(np.clip(np.dot(t_est, t_gt) / norms, -1.0, 1.0)))
    return float(min(angle, 180.0 - angle))


def pose_error_deg(R_est, t_est, R_gt, t_gt) -> float:
    """Relative pose error: max(rotation error, translation direction error) in degrees;
    inf when there is no estimate."""
    if R_est is None or t_est is None:
        return float("inf")
    return max(rotation_error_deg(R_est, R_gt), translation_error_deg(t_est, t_gt))


def success_rates(errors: Sequence[float], thresholds=THRESHOLDS) -> dict[float, float]:
    """Fraction of pairs with error strictly below each threshold."""
    errors = np.asarray(errors, np.float64)
    return {thr: float(np.mean(errors < thr)) if len(errors) else 0.0 for thr in thresholds}


def exact_auc(errors: Sequence[float], thresholds=THRESHOLDS) -> dict[float, float]:
    """Area under the recall-vs-error curve up to each threshold, divided by it.

    The recall curve steps through (0, 0) and (e_i, i / n) for the sorted errors
    e_1..e_n, is held flat up to the threshold and integrated with the trapezoid rule.
    """
    errors = np.sort(np.asarray(errors, np.float64))
    curve_x = np.concatenate([[0.0], errors])
    curve_y = np.linspace(0.0, 1.0, len(curve_x))
    aucs = {}
    for thr in thresholds:
        last = int(np.searchsorted(curve_x, thr))
        x = np.concatenate([curve_x[:last], [thr]])
        y = np.concatenate([curve_y[:last], [curve_y[last - 1]]])
        aucs[thr] = float(np.sum((x[1:] - x[:-1]) * (y[1:] + y[:-1]) / 2.0) / thr)
    return aucs


def _finite_mean(values: np.ndarray) -> float:
    values = np.asarray(values, np.float64)
    if not len(values) or not np.isfinite(values).all():
        return float("inf")
    return float(values.mean())
