"""Helpers for annotators: predicted partners, suggestions from a matcher, live QA and
the comparison of two annotators.

Landmarks are expert input, so transforms are fitted by least squares to all of them
(no sampling); ``model`` is "similarity", "affine" or "homography". Points are (x, y)
pixels of the original images; image 0 is the moving image, image 1 the fixed one.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from matchers.geometry import MIN_MATCHES, warp_points
from matchers.types import Matches

ASSIST_MODELS = ("similarity", "affine", "homography")
PATCH_RADIUS = 15  # template half-size for the correlation refinement, pixels of image 1
SEARCH_RADIUS = 20  # how far the refinement may move the fitted prediction
MIN_CORRELATION = 0.5  # below this the correlation peak is not trusted
OUTLIER_MIN_PX = 3.0  # residuals below this are never flagged


def fit_transform(points0: np.ndarray, points1: np.ndarray, model: str) -> np.ndarray | None:
    """Least-squares 3x3 H_0to1 of ``model``; None with fewer points than it needs or
    when the points are degenerate."""
    points0, points1 = np.asarray(points0, np.float64), np.asarray(points1, np.float64)
    if len(points0) < MIN_MATCHES[model]:
        return None
    if model == "homography":
        H, _ = cv2.findHomography(points0, points1, 0)
        return H if H is not None and np.isfinite(H).all() else None
    x, y = points0[:, 0], points0[:, 1]
    ones, zeros = np.ones_like(x), np.zeros_like(x)
    if model == "similarity":  # [a -b tx; b a ty]
        rows = np.concatenate([np.stack([x, -y, ones, zeros], 1), np.stack([y, x, zeros, ones], 1)])
        (a, b, tx, ty), _, rank, _ = np.linalg.lstsq(rows, points1.T.reshape(-1), rcond=None)
        matrix, full_rank = np.array([[a, -b, tx], [b, a, ty]]), rank == 4
    else:
        design = np.stack([x, y, ones], 1)
        solution, _, rank, _ = np.linalg.lstsq(design, points1, rcond=None)
        matrix, full_rank = solution.T, rank == 3
    return np.vstack([matrix, [0, 0, 1]]) if full_rank else None


@dataclass(frozen=True)
class Prediction:
    point: tuple[float, float]  # in image 1
    correlation: float  # NCC at the refined point; nan when not refined
    refined: bool  # the correlation peak moved the fitted prediction


def predict_partner(
    point0, points0, points1, grey0: np.ndarray, grey1: np.ndarray, model: str = "affine"
) -> Prediction | None:
    """Where ``point0`` lands in image 1 by the transform fitted to the landmarks, refined
    by normalised cross-correlation of image 0 resampled into image 1's frame; None when
    too few landmarks exist to fit ``model`` (fewer points fall back to simpler models)."""
    H = None
    for candidate in ASSIST_MODELS[: ASSIST_MODELS.index(model) + 1][::-1]:
        H = fit_transform(points0, points1, candidate)
        if H is not None:
            break
    if H is None:
        return None
    predicted = warp_points(np.reshape(point0, (1, 2)), H)[0]
    refined = _correlate(predicted, H, grey0, grey1)
    if refined is None:
        return Prediction((float(predicted[0]), float(predicted[1])), float("nan"), False)
    return Prediction(*refined, True)


def _correlate(predicted, H, grey0, grey1):
    """(point, score) of the NCC peak near ``predicted``, or None when untrusted."""
    r, s = PATCH_RADIUS, SEARCH_RADIUS
    cx, cy = np.round(predicted).astype(int)
    height, width = grey1.shape
    if not (r + s <= cx < width - r - s and r + s <= cy < height - r - s):
        return None
    # The template: image 0 seen through H in image 1's pixel grid around the prediction.
    offset = np.array([[1, 0, -(cx - r)], [0, 1, -(cy - r)], [0, 0, 1]], np.float64)
    template = cv2.warpPerspective(
        grey0.astype(np.float32), offset @ H, (2 * r + 1, 2 * r + 1), flags=cv2.INTER_LINEAR
    )
    if template.std() < 1e-3:
        return None
    search = grey1[cy - r - s : cy + r + s + 1, cx - r - s : cx + r + s + 1].astype(np.float32)
    scores = cv2.matchTemplate(search, template, cv2.TM_CCOEFF_NORMED)
    iy, ix = np.unravel_index(int(np.argmax(scores)), scores.shape)
    if scores[iy, ix] < MIN_CORRELATION:
        return None
    dx = _parabola_peak(scores[iy, max(ix - 1, 0) : ix + 2]) if 0 < ix < 2 * s else 0.0
    dy = _parabola_peak(scores[max(iy - 1, 0) : iy + 2, ix]) if 0 < iy < 2 * s else 0.0
    # The template sat where the fit put the point; the peak is how far the content moved.
    point = (float(predicted[0] + ix - s + dx), float(predicted[1] + iy - s + dy))
    return point, float(scores[iy, ix])


def _parabola_peak(values: np.ndarray) -> float:
    left, centre, right = values
    curvature = left - 2 * centre + right
    return float(0.5 * (left - right) / curvature) if curvature < 0 else 0.0


def leave_one_out(points0, points1, model: str = "affine") -> np.ndarray:
    """Each landmark's residual (px) under the transform fitted to all the others; nan
    when the others are too few for ``model``."""
    points0, points1 = np.asarray(points0, np.float64), np.asarray(points1, np.float64)
    residuals = np.full(len(points0), np.nan)
    for i in range(len(points0)):
        keep = np.arange(len(points0)) != i
        H = fit_transform(points0[keep], points1[keep], model)
        if H is not None:
            residuals[i] = np.linalg.norm(warp_points(points0[i : i + 1], H)[0] - points1[i])
    return residuals


def outlier_flags(residuals: np.ndarray) -> np.ndarray:
    """Residuals far above the rest: beyond median + 3 robust sigmas (MAD) and 3 px."""
    finite = residuals[np.isfinite(residuals)]
    if len(finite) < 3:
        return np.zeros(len(residuals), bool)
    median = np.median(finite)
    sigma = 1.4826 * np.median(np.abs(finite - median))
    limit = max(median + 3 * sigma, OUTLIER_MIN_PX)
    return np.isfinite(residuals) & (residuals > limit)


def spread_suggestions(
    matches: Matches, inliers: np.ndarray, count: int, existing0=(), min_distance: float = 10.0
) -> np.ndarray:
    """Up to ``count`` inlier matches spread over image 0 (farthest-point order starting at
    the most confident), away from existing landmarks: (K, 5) rows x0, y0, x1, y1, conf."""
    candidates = np.flatnonzero(np.asarray(inliers, bool))
    kpts0 = matches.kpts0[candidates].astype(np.float64)
    existing = np.reshape(np.asarray(existing0, np.float64), (-1, 2))
    nearest = np.full(len(candidates), np.inf)
    for point in existing:
        nearest = np.minimum(nearest, np.linalg.norm(kpts0 - point, axis=1))
    chosen: list[int] = []
    order = np.argsort(-matches.confidence[candidates])
    while len(chosen) < count and len(candidates):
        if not existing.size and not chosen:
            pick = int(order[0])
        else:
            pick = int(np.argmax(nearest))
        if nearest[pick] < min_distance:
            break
        chosen.append(pick)
        nearest = np.minimum(nearest, np.linalg.norm(kpts0 - kpts0[pick], axis=1))
    picked = candidates[chosen]
    return np.column_stack(
        [matches.kpts0[picked], matches.kpts1[picked], matches.confidence[picked]]
    ).astype(np.float64)


@dataclass(frozen=True)
class Agreement:
    """How two annotators' landmarks of one pair agree."""

    matched: int  # landmarks paired by mutual nearest neighbour in image 0
    only_first: int
    only_second: int
    distance0: np.ndarray  # (matched,) px between their image-0 points
    distance1: np.ndarray  # (matched,) px between their image-1 points


def compare_annotators(first0, first1, second0, second1, radius: float = 15.0) -> Agreement:
    """Pair two annotators' landmarks by mutual nearest neighbour of their image-0 points
    within ``radius`` px, and measure the disagreement in both images."""
    first0, first1 = np.reshape(first0, (-1, 2)), np.reshape(first1, (-1, 2))
    second0, second1 = np.reshape(second0, (-1, 2)), np.reshape(second1, (-1, 2))
    if not len(first0) or not len(second0):
        empty = np.zeros(0)
        return Agreement(0, len(first0), len(second0), empty, empty)
    distances = np.linalg.norm(first0[:, None] - second0[None], axis=2)
    forward, backward = distances.argmin(1), distances.argmin(0)
    pairs = [
        (i, j) for i, j in enumerate(forward) if backward[j] == i and distances[i, j] <= radius
    ]
    i, j = (np.array([p[k] for p in pairs], int) for k in (0, 1))
    return Agreement(
        len(pairs),
        len(first0) - len(pairs),
        len(second0) - len(pairs),
        np.linalg.norm(first0[i] - second0[j], axis=1),
        np.linalg.norm(first1[i] - second1[j], axis=1),
    )
