"""Non-rigid registration from matches: an affine fit, then a cubic B-spline free-form
deformation optimised under the matches (as the paper registers tissue sections).

The deformation is a displacement field on a regular grid of control points; its
coefficients minimise the squared residuals of the matches plus a bending penalty
(second differences of the coefficients) and a small shrinkage, reweighted with Huber
weights so that the few outliers an affine inlier test lets through lose their pull.
The deformation is kept only when it predicts held-out matches better than the affine
(k-fold cross-validation). Two fields are fitted: forward (image-0 points -> image 1) for
transferring landmarks, backward (image-1 grid -> image 0) for resampling image 0 onto
image 1's pixels. Image 0 is the moving image.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .geometry import EstimatorOptions, Geometry, warp_points


@dataclass(frozen=True)
class BSplineOptions:
    spacing: float = 64.0  # control-point spacing in pixels of the field's image
    smoothness: float = 0.02  # weight of the bending penalty, relative to the data term
    shrinkage: float = 0.001  # pull of every coefficient to zero: far from matches, affine only
    inlier_factor: float = 4.0  # keep matches within this many RANSAC thresholds of the affine
    huber: float = 3.0  # px; residuals above it are down-weighted
    iterations: int = 5  # reweighting rounds
    min_matches: int = 30  # fewer matches near the affine leave it alone
    folds: int = 5  # cross-validation: the deformation must predict held-out matches better


class BSplineField:
    """A 2D displacement field d(x) = sum_k B_k(x) c_k on a cubic B-spline grid."""

    def __init__(self, size: tuple[int, int], spacing: float, coefficients: np.ndarray):
        self.size, self.spacing = size, spacing  # size = (W, H) of the domain
        self.coefficients = coefficients  # (gy, gx, 2)

    @staticmethod
    def grid_shape(size: tuple[int, int], spacing: float) -> tuple[int, int]:
        width, height = size
        return int(np.ceil(height / spacing)) + 3, int(np.ceil(width / spacing)) + 3

    @staticmethod
    def basis(points: np.ndarray, size, spacing: float) -> tuple[np.ndarray, np.ndarray]:
        """(N, 16) control-point indices and weights of each point's support."""
        gy, gx = BSplineField.grid_shape(size, spacing)
        u = np.clip(points[:, 0] / spacing, 0, gx - 3 - 1e-9)
        v = np.clip(points[:, 1] / spacing, 0, gy - 3 - 1e-9)
        iu, iv = np.floor(u).astype(int), np.floor(v).astype(int)
        wu, wv = _cubic_weights(u - iu), _cubic_weights(v - iv)
        index = (iv[:, None, None] + np.arange(4)[None, :, None]) * gx + (
            iu[:, None, None] + np.arange(4)[None, None, :]
        )
        weight = wv[:, :, None] * wu[:, None, :]
        return index.reshape(-1, 16), weight.reshape(-1, 16)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) displacements at (N, 2) points."""
        index, weight = self.basis(np.asarray(points, np.float64), self.size, self.spacing)
        flat = self.coefficients.reshape(-1, 2)
        return np.einsum("nk,nkc->nc", weight, flat[index])

    def dense(self, size: tuple[int, int]) -> np.ndarray:
        """(H, W, 2) displacements at every pixel centre of a (W, H) grid; the tensor
        product of the basis makes this two small matrix products per component."""
        gy, gx = self.coefficients.shape[:2]
        along_x = _basis_matrix(np.arange(size[0]), self.spacing, gx)
        along_y = _basis_matrix(np.arange(size[1]), self.spacing, gy)
        return np.einsum("yi,ijc,xj->yxc", along_y, self.coefficients, along_x)

    @classmethod
    def fit(cls, points, displacements, size, options: BSplineOptions) -> BSplineField:
        """Coefficients minimising Huber-weighted residuals plus the bending penalty."""
        points = np.asarray(points, np.float64)
        displacements = np.asarray(displacements, np.float64)
        gy, gx = cls.grid_shape(size, options.spacing)
        index, weight = cls.basis(points, size, options.spacing)
        design = np.zeros((len(points), gy * gx))
        np.add.at(design, (np.arange(len(points))[:, None], index), weight)
        penalty = _bending(gy, gx)
        scale = len(points) / (gy * gx)
        regulariser = scale * (
            options.smoothness * penalty.T @ penalty + options.shrinkage * np.eye(gy * gx)
        )
        robust = np.ones(len(points))
        for _ in range(options.iterations):
            weighted = design * robust[:, None]
            coefficients = np.linalg.solve(
                weighted.T @ design + regulariser,
                weighted.T @ displacements,
            )
            residual = np.linalg.norm(design @ coefficients - displacements, axis=1)
            robust = np.minimum(1.0, options.huber / np.maximum(residual, 1e-12))
        return cls(size, options.spacing, coefficients.reshape(gy, gx, 2))


def _cubic_weights(t: np.ndarray) -> np.ndarray:
    """(N, 4) uniform cubic B-spline weights at fractional positions t in [0, 1)."""
    return (
        np.stack([(1 - t) ** 3, 3 * t**3 - 6 * t**2 + 4, -3 * t**3 + 3 * t**2 + 3 * t + 1, t**3], 1)
        / 6.0
    )


def _basis_matrix(coordinates: np.ndarray, spacing: float, count: int) -> np.ndarray:
    """(N, count) 1D cubic B-spline weights of each coordinate (clipped like ``basis``)."""
    u = np.clip(coordinates / spacing, 0, count - 3 - 1e-9)
    start = np.floor(u).astype(int)
    matrix = np.zeros((len(u), count))
    np.put_along_axis(matrix, start[:, None] + np.arange(4), _cubic_weights(u - start), axis=1)
    return matrix


def _bending(gy: int, gx: int) -> np.ndarray:
    """Second differences of a (gy, gx) grid along x, along y and mixed, as a matrix."""
    index = np.arange(gy * gx).reshape(gy, gx)
    rows = []
    for a, b, c in (
        (index[:, :-2], index[:, 1:-1], index[:, 2:]),
        (index[:-2], index[1:-1], index[2:]),
    ):
        for i, j, k in zip(a.ravel(), b.ravel(), c.ravel(), strict=True):
            rows.append({i: 1.0, j: -2.0, k: 1.0})
    for i, j, k, m in zip(
        index[:-1, :-1].ravel(),
        index[:-1, 1:].ravel(),
        index[1:, :-1].ravel(),
        index[1:, 1:].ravel(),
        strict=True,
    ):
        rows.append({i: 1.0, j: -1.0, k: -1.0, m: 1.0})
    matrix = np.zeros((len(rows), gy * gx))
    for r, entries in enumerate(rows):
        for column, value in entries.items():
            matrix[r, column] = value
    return matrix


@dataclass(frozen=True)
class NonRigid:
    """Affine H_0to1 plus B-spline corrections in both directions."""

    affine: np.ndarray  # 3x3
    forward: BSplineField | None  # over image 0: p0 -> residual to image 1
    backward: BSplineField | None  # over image 1: p1 -> residual to image 0
    matches_used: int
    reason: str = ""  # why the warp stayed affine (empty when the fields are fitted)

    def transform_points(self, points0: np.ndarray) -> np.ndarray:
        """Image-0 points in image-1 pixels."""
        moved = warp_points(points0, self.affine)
        return moved if self.forward is None else moved + self.forward(points0)

    def warp_image(self, image0: np.ndarray, size1: tuple[int, int]) -> np.ndarray:
        """Image 0 resampled onto image 1's (W1, H1) grid, zero outside."""
        width, height = size1
        ys, xs = np.mgrid[0:height, 0:width]
        grid = np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float64)
        maps = warp_points(grid, np.linalg.inv(self.affine)).reshape(height, width, 2)
        if self.backward is not None:
            maps = maps + self.backward.dense(size1)
        maps = maps.astype(np.float32)
        return cv2.remap(
            image0,
            maps[..., 0],
            maps[..., 1],
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )


def register_nonrigid(
    kpts0: np.ndarray,
    kpts1: np.ndarray,
    size0: tuple[int, int],
    size1: tuple[int, int],
    affine: Geometry | None = None,
    options: BSplineOptions | None = None,
    estimator: EstimatorOptions | None = None,
) -> NonRigid | None:
    """Affine RANSAC fit (or ``affine`` when given), then B-spline fields fitted to the
    matches near it; None when the affine fit fails. ``size0``/``size1`` are (W, H)."""
    options = options or BSplineOptions()
    estimator = estimator or EstimatorOptions(model="affine")
    affine = affine or estimator.fit(kpts0, kpts1)
    if not affine.success:
        return None
    kpts0, kpts1 = np.asarray(kpts0, np.float64), np.asarray(kpts1, np.float64)
    residual = np.linalg.norm(warp_points(kpts0, affine.matrix) - kpts1, axis=1)
    near = residual < options.inlier_factor * estimator.threshold
    used = int(near.sum())
    if used < options.min_matches:
        reason = f"only {used} matches near the affine (a deformation needs {options.min_matches})"
        return NonRigid(affine.matrix, None, None, used, reason)
    p0, p1 = kpts0[near], kpts1[near]
    offsets = p1 - warp_points(p0, affine.matrix)
    affine_error, deformed_error = _held_out_errors(p0, offsets, size0, options)
    if deformed_error >= affine_error:
        reason = (
            f"the deformation does not predict held-out matches better than the affine "
            f"(median {deformed_error:.2f} vs {affine_error:.2f} px)"
        )
        return NonRigid(affine.matrix, None, None, used, reason)
    forward = BSplineField.fit(p0, offsets, size0, options)
    inverse = np.linalg.inv(affine.matrix)
    backward = BSplineField.fit(p1, p0 - warp_points(p1, inverse), size1, options)
    return NonRigid(affine.matrix, forward, backward, used)


def _held_out_errors(points, offsets, size, options: BSplineOptions) -> tuple[float, float]:
    """Median held-out residual (px) of the affine alone and with a field fitted to the
    other folds: a deformation only fitted to noise predicts unseen matches worse."""
    fold = np.arange(len(points)) % options.folds
    np.random.default_rng(0).shuffle(fold)
    affine, deformed = [], []
    for k in range(options.folds):
        held = fold == k
        field = BSplineField.fit(points[~held], offsets[~held], size, options)
        affine.append(np.linalg.norm(offsets[held], axis=1))
        deformed.append(np.linalg.norm(offsets[held] - field(points[held]), axis=1))
    return float(np.median(np.concatenate(affine))), float(np.median(np.concatenate(deformed)))
