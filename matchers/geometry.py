"""Robust two-view geometry from matches, and warps of images and points.

Conventions: ``H_0to1`` maps pixels of image 0 (source, moving) to image 1 (target,
fixed); similarity and affine models are returned as 3x3 matrices with last row
(0, 0, 1). ``F`` satisfies x1^T F x0 = 0 in pixels; ``E`` satisfies the same in
normalised camera coordinates (x = K^-1 [u, v, 1]). Estimation never raises for
too few or degenerate matches: it returns a ``Geometry`` with ``success`` False
and a ``reason``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import cv2
import numpy as np

MODELS = ("similarity", "affine", "homography", "fundamental", "essential")
PLANAR_MODELS = ("similarity", "affine", "homography")
RANSAC_SEED = 0  # OpenCV's sampler is seeded before every fit (its state is per thread)
MIN_MATCHES: Mapping[str, int] = MappingProxyType(
    {"similarity": 2, "affine": 3, "homography": 4, "fundamental": 8, "essential": 5}
)
METHODS: Mapping[str, int] = MappingProxyType(
    {
        "ransac": cv2.RANSAC,
        "lmeds": cv2.LMEDS,
        "magsac": cv2.USAC_MAGSAC,  # MAGSAC++
        "usac": cv2.USAC_DEFAULT,
        "usac_accurate": cv2.USAC_ACCURATE,
        "usac_fast": cv2.USAC_FAST,
        "usac_prosac": cv2.USAC_PROSAC,  # samples by confidence order
        "usac_parallel": cv2.USAC_PARALLEL,
    }
)
# OpenCV's partial-affine (similarity) estimator only takes RANSAC and LMedS.
SUPPORTED_METHODS: Mapping[str, tuple[str, ...]] = MappingProxyType(
    {model: ("ransac", "lmeds") if model == "similarity" else tuple(METHODS) for model in MODELS}
)


@dataclass(frozen=True, eq=False)
class Geometry:
    """The outcome of a robust estimation.

    Attributes:
        model: one of ``MODELS``.
        matrix: 3x3 float64 (H_0to1, F or E), None when estimation failed.
        inliers: (N,) bool, which input matches agree with ``matrix``.
        success: whether a model was found.
        reason: why not, empty on success.
    """

    model: str
    matrix: np.ndarray | None
    inliers: np.ndarray
    success: bool
    reason: str = ""

    @property
    def num_inliers(self) -> int:
        return int(self.inliers.sum())

    @classmethod
    def failure(cls, model: str, count: int, reason: str) -> Geometry:
        return cls(model, None, np.zeros(count, bool), False, reason)


@dataclass(frozen=True)
class EstimatorOptions:
    """A robust fit's settings; the defaults are the paper's evaluation protocol."""

    model: str = "affine"  # one of MODELS
    method: str = "ransac"  # one of SUPPORTED_METHODS[model]
    threshold: float = 3.0  # inlier threshold in pixels
    confidence: float = 0.99999  # RANSAC success probability
    max_iters: int = 2000  # OpenCV's default iteration cap

    def fit(self, kpts0, kpts1, scores=None, K0=None, K1=None) -> Geometry:
        """Fit ``model`` to matches with the robust ``method``.

        Args:
            kpts0, kpts1: (N, 2) matched points in pixels of image 0 and image 1.
            scores: optional (N,) match confidences; PROSAC samples in their order.
            K0, K1: 3x3 intrinsics, needed by "essential" (whose threshold is then divided
                by the mean focal length, as the paper's evaluation does).

        Raises:
            ValueError: an unknown model or method, or one this model does not support
                (a programming error, unlike too few matches).
        """
        return _estimate(kpts0, kpts1, self, K0, K1, scores)

    def chance_inliers(self, kpts0, kpts1, K0=None, K1=None, trials: int = 5) -> int:
        """The most inliers this fit finds on the same points paired at random (kpts1
        shuffled, seeded), over ``trials`` shuffles: how many matches a wrong model
        explains by chance, given how many there are and where they lie. A fit with not
        clearly more inliers than this is no evidence of the transform."""
        rng = np.random.default_rng(RANSAC_SEED)
        kpts1 = np.asarray(kpts1).reshape(-1, 2)
        return max(
            self.fit(kpts0, kpts1[rng.permutation(len(kpts1))], K0=K0, K1=K1).num_inliers
            for _ in range(trials)
        )


def _estimate(kpts0, kpts1, options: EstimatorOptions, K0, K1, scores) -> Geometry:
    model, method = options.model, options.method
    if model not in MODELS:
        raise ValueError(f"unknown model {model!r}; choose one of {MODELS}")
    if method not in SUPPORTED_METHODS[model]:
        raise ValueError(f"{model} supports the methods {SUPPORTED_METHODS[model]}, not {method!r}")
    kpts0 = np.asarray(kpts0, np.float64).reshape(-1, 2)
    kpts1 = np.asarray(kpts1, np.float64).reshape(-1, 2)
    count = len(kpts0)
    if len(kpts1) != count:
        raise ValueError(f"kpts0 and kpts1 differ in length: {count} vs {len(kpts1)}")
    if count < MIN_MATCHES[model]:
        return Geometry.failure(
            model, count, f"{count} matches; fitting a {model} needs at least {MIN_MATCHES[model]}"
        )
    if not (np.isfinite(kpts0).all() and np.isfinite(kpts1).all()):
        return Geometry.failure(model, count, "matches contain non-finite coordinates")
    if model == "essential" and (K0 is None or K1 is None):
        return Geometry.failure(model, count, "an essential matrix needs intrinsics K0 and K1")

    order = np.arange(count)
    if method == "usac_prosac" and scores is not None:
        order = np.argsort(-np.asarray(scores), kind="stable")
    cv2.setRNGSeed(RANSAC_SEED)  # the same matches always give the same fit
    try:
        matrix, mask = _fit(
            kpts0[order],
            kpts1[order],
            model,
            METHODS[method],
            options.threshold,
            options.confidence,
            options.max_iters,
            K0,
            K1,
        )
    except cv2.error as error:
        return Geometry.failure(model, count, f"OpenCV could not fit a {model}: {error.err}")
    if matrix is None or not np.isfinite(matrix).all():
        return Geometry.failure(model, count, f"no {model} found (degenerate or too few inliers)")
    inliers = np.zeros(count, bool)
    inliers[order] = np.asarray(mask).reshape(-1).astype(bool)
    return Geometry(model, matrix, inliers, True)


def _fit(kpts0, kpts1, model, flag, threshold, confidence, max_iters, K0, K1):
    if model in ("similarity", "affine"):
        estimator = cv2.estimateAffinePartial2D if model == "similarity" else cv2.estimateAffine2D
        matrix, mask = estimator(
            kpts0,
            kpts1,
            method=flag,
            ransacReprojThreshold=threshold,
            maxIters=max_iters,
            confidence=confidence,
        )
        return (None if matrix is None else as_3x3(matrix)), mask
    if model == "homography":
        return cv2.findHomography(
            kpts0,
            kpts1,
            method=flag,
            ransacReprojThreshold=threshold,
            maxIters=max_iters,
            confidence=confidence,
        )
    if model == "fundamental":
        matrix, mask = cv2.findFundamentalMat(
            kpts0,
            kpts1,
            method=flag,
            ransacReprojThreshold=threshold,
            confidence=confidence,
            maxIters=max_iters,
        )
        return (None if matrix is None or matrix.shape != (3, 3) else matrix), mask
    return _fit_essential(kpts0, kpts1, flag, threshold, confidence, max_iters, K0, K1)


def _fit_essential(kpts0, kpts1, flag, threshold, confidence, max_iters, K0, K1):
    normalised0, normalised1 = normalise(kpts0, K0), normalise(kpts1, K1)
    focal = np.mean([K0[0, 0], K0[1, 1], K1[0, 0], K1[1, 1]])
    stacked, mask = cv2.findEssentialMat(
        normalised0,
        normalised1,
        np.eye(3),
        method=flag,
        prob=confidence,
        threshold=threshold / focal,
        maxIters=max_iters,
    )
    if stacked is None or mask is None:
        return None, mask
    # Several solutions may come back stacked; keep the one most points see in front.
    best, best_count = None, -1
    for candidate in np.split(stacked, len(stacked) // 3):
        count, _, _, _ = cv2.recoverPose(
            candidate, normalised0, normalised1, np.eye(3), mask=mask.copy()
        )
        if count > best_count:
            best, best_count = candidate, count
    return best, mask


def normalise(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 2) pixels -> (N, 2) normalised camera coordinates with intrinsics K (3x3)."""
    K = np.asarray(K, np.float64)
    return (np.asarray(points, np.float64) - K[:2, 2]) / np.array([K[0, 0], K[1, 1]])


def relative_pose(
    E: np.ndarray,
    kpts0: np.ndarray,
    kpts1: np.ndarray,
    K0: np.ndarray,
    K1: np.ndarray,
    inliers: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotation R (3x3), unit translation t (3,) with X1 = R X0 + t, and the (N,) bool
    mask of matches that pass the cheirality check, from an essential matrix."""
    normalised0, normalised1 = normalise(kpts0, K0), normalise(kpts1, K1)
    mask = np.ones(len(normalised0), np.uint8) if inliers is None else inliers.astype(np.uint8)
    _, R, t, mask = cv2.recoverPose(E, normalised0, normalised1, np.eye(3), mask=mask.copy())
    return R, t.reshape(3), mask.reshape(-1).astype(bool)


def as_3x3(matrix: np.ndarray) -> np.ndarray:
    """A 2x3 affine or a 3x3 matrix as a float64 3x3 matrix."""
    matrix = np.asarray(matrix, np.float64)
    if matrix.shape == (2, 3):
        return np.vstack([matrix, [0.0, 0.0, 1.0]])
    if matrix.shape != (3, 3):
        raise ValueError(f"expected a 2x3 or 3x3 matrix, got shape {matrix.shape}")
    return matrix


def warp_points(points: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Apply a 3x3 (or 2x3 affine) transform to (N, 2) points; points sent to
    infinity come back as inf."""
    H = as_3x3(H)
    points = np.asarray(points, np.float64).reshape(-1, 2)
    projected = points @ H[:, :2].T + H[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        result = projected[:, :2] / projected[:, 2:]
    result[~np.isfinite(result)] = np.inf
    return result


def stretch(H: np.ndarray, point: tuple[float, float]) -> float:
    """How unevenly a 3x3 warp ``H`` stretches the neighbourhood of ``point``: the ratio
    of the largest to the smallest singular value of its Jacobian there (1 for a
    similarity; infinite where it folds or collapses)."""
    x, y = point
    u, v, w = H @ np.array([x, y, 1.0])
    jacobian = (H[:2, :2] - np.outer([u / w, v / w], H[2, :2])) / w
    largest, smallest = np.linalg.svd(jacobian, compute_uv=False)
    return float(largest / smallest) if smallest > 1e-12 * max(largest, 1.0) else float("inf")


@dataclass(frozen=True)
class PlanarParts:
    """A planar warp's linear part as R(rotation) @ [[scale_x, shear * scale_x], [0, scale_y]]
    plus a translation; ``perspective`` is a homography's last row (0, 0 for affine).
    A negative ``scale_y`` means a reflection."""

    rotation_deg: float
    scale_x: float
    scale_y: float
    shear: float
    translation: tuple[float, float]
    perspective: tuple[float, float]


def decompose_planar(H: np.ndarray) -> PlanarParts:
    """Rotation, scales, shear and translation of a 3x3 (or 2x3) warp, normalised so that
    H[2, 2] = 1; a homography's linear part is the one it has at the origin."""
    H = as_3x3(H)
    H = H / H[2, 2]
    a, c = H[0, 0], H[1, 0]
    scale_x = float(np.hypot(a, c))
    angle = float(np.arctan2(c, a))
    cos, sin = np.cos(angle), np.sin(angle)
    upper = np.array([[cos, sin], [-sin, cos]]) @ H[:2, :2]  # R^T A: upper triangular
    return PlanarParts(
        float(np.degrees(angle)),
        scale_x,
        float(upper[1, 1]),
        float(upper[0, 1] / scale_x) if scale_x else 0.0,
        (float(H[0, 2]), float(H[1, 2])),
        (float(H[2, 0]), float(H[2, 1])),
    )


def warp_image(
    image0: np.ndarray, H_0to1: np.ndarray, size1: tuple[int, int], interpolation=cv2.INTER_LINEAR
) -> np.ndarray:
    """Resample image 0 (source) onto the pixel grid of image 1 (target).

    Args:
        image0: (H0, W0[, C]) array.
        H_0to1: 3x3 or 2x3 transform from image-0 to image-1 pixels.
        size1: (W1, H1) of the output grid.

    Returns:
        (H1, W1[, C]) array, zero where image 0 does not reach.
    """
    return cv2.warpPerspective(
        image0,
        as_3x3(H_0to1),
        tuple(int(v) for v in size1),
        flags=interpolation,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )


def fundamental_from_essential(E: np.ndarray, K0: np.ndarray, K1: np.ndarray) -> np.ndarray:
    """F = K1^-T E K0^-1, so that x1^T F x0 = 0 in pixels."""
    return np.linalg.inv(K1).T @ E @ np.linalg.inv(K0)


def epipolar_lines(points0: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(N, 3) lines a x + b y + c = 0 in image 1, normalised so a^2 + b^2 = 1."""
    homogeneous = np.hstack(
        [np.asarray(points0, np.float64).reshape(-1, 2), np.ones((len(points0), 1))]
    )
    lines = homogeneous @ np.asarray(F, np.float64).T
    return lines / np.maximum(np.linalg.norm(lines[:, :2], axis=1, keepdims=True), 1e-12)


def symmetric_epipolar_distance(kpts0: np.ndarray, kpts1: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(N,) mean of the two point-to-epipolar-line distances in pixels."""
    kpts0 = np.asarray(kpts0, np.float64).reshape(-1, 2)
    kpts1 = np.asarray(kpts1, np.float64).reshape(-1, 2)
    lines1 = epipolar_lines(kpts0, F)
    lines0 = epipolar_lines(kpts1, np.asarray(F).T)
    distance1 = np.abs(np.sum(lines1[:, :2] * kpts1, axis=1) + lines1[:, 2])
    distance0 = np.abs(np.sum(lines0[:, :2] * kpts0, axis=1) + lines0[:, 2])
    return 0.5 * (distance0 + distance1)


def rectify_pair(
    image0: np.ndarray, image1: np.ndarray, F: np.ndarray, kpts0: np.ndarray, kpts1: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    """Warp both images so epipolar lines become the same rows (the "warp" of a
    fundamental matrix); None when OpenCV finds no rectification."""
    height, width = image1.shape[:2]
    ok, H0, H1 = cv2.stereoRectifyUncalibrated(
        np.asarray(kpts0, np.float64).reshape(-1, 1, 2),
        np.asarray(kpts1, np.float64).reshape(-1, 1, 2),
        np.asarray(F, np.float64),
        (width, height),
    )
    if not ok:
        return None
    return warp_image(image0, H0, (width, height)), warp_image(image1, H1, (width, height))
