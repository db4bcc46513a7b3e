"""Learning-free global similarity alignment of two images of different modalities.

The similarity measure is the polarity-blind gradient-orientation field of
``bench/gt_consistency.py``: the doubled-angle gradient (gx + i gy)^2, smoothed, as a complex
field of unit orientation weighted by the square root of the gradient magnitude. Two images
of one scene in different modalities share where their edges are and how they run, not their
sign or contrast, and this field keeps exactly that. The real part of sum(z1 * conj(z0))
scores an alignment, and FFTs give it for every translation at once (the idea of FFT
normalised-gradient-field alignment, arXiv 2110.10156).

Coarse to fine on a pyramid of the field, built by area-averaging the fine level's tensor so
that fine texture survives as coherent orientation at the coarse levels:
1. exhaustive search over rotation (all 360 degrees, so both of the ambiguous half turns) and
   scale (0.5-2 around the images' area ratio, and around 1) at a 64-px level, the
   translation of each by FFT correlation;
2. the best candidates refined at a 128-px level, the best of those at a 256-px level and the
   k kept at up to 512 px: neighbours and the parabola vertex on rotation and log-scale, the
   translation re-found (with a sub-pixel peak) near its prediction.
Where an image's border is black fill (a resampled image on a canvas), the other image's
frame is an edge visible in it, so that image is padded with black before its gradient.

Image 0 is the moving image, image 1 the fixed one. Matrices map image-0 pixels to image-1
pixels, (x, y), (0, 0) the centre of the top-left pixel (OpenCV).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import cv2
import numpy as np

from .metrics import corner_error

LEVEL_SIDES = (64, 128, 256)  # longest side of image 1 at the coarse, middle and fine levels
POLISH_SIDE = 512  # longest side of image 1 for the last refinement of the k kept
WEIGHT_POWER = 0.25  # field magnitude = tensor magnitude (|g|^2) ** this = sqrt(|g|)
SIGMA = 1.0  # gradient smoothing at the fine level, pixels
COARSE_ANGLE_STEP = 8.0  # degrees between the rotations of the exhaustive search
SCALE_RANGE = (0.5, 2.0)  # scales searched, around the images' area ratio and around 1
COARSE_SCALE_STEP = np.log(4.0) / 6  # log-scale step of the exhaustive search
CANDIDATES = 8  # coarse optima carried to the middle level
FINALISTS = 3  # middle-level optima carried to the fine level (at least k)
SEARCH_RADIUS = 3  # pixels around the predicted translation searched at finer levels
MARGIN = 8  # pixels of padding around image 1 at the finer levels
BLACK = 2.0 / 255  # grey value up to which a border pixel counts as black fill
CANVAS_FILL = 0.2  # share of black border pixels that marks an image as a resampled canvas
DISTINCT_PX = 4.0  # hypotheses whose corners differ less than this (image-1 px) are one


@dataclass(frozen=True)
class AlignmentHypothesis:
    """One similarity from image 0 to image 1.

    Attributes:
        matrix: (3, 3) float64, image-0 pixels to image-1 pixels.
        score: cosine similarity of the two orientation fields (image 0's warped by
            ``matrix``; the energy outside the overlap counts too), in [-1, 1]: under 0.1
            for unrelated images, 0.15-0.9 for aligned ones.
        angle_deg: rotation, atan2(matrix[1, 0], matrix[0, 0]) in degrees (y points down).
        scale: isotropic scale, image-0 pixels to image-1 pixels.
    """

    matrix: np.ndarray
    score: float
    angle_deg: float
    scale: float


def _is_canvas(grey: np.ndarray) -> bool:
    """Whether the image's border is mostly black fill (a resampled image on a canvas)."""
    ring = np.concatenate([grey[0], grey[-1], grey[:, 0], grey[:, -1]])
    return float(np.mean(ring <= BLACK)) >= CANVAS_FILL


def resize_matrix(factor_x: float, factor_y: float) -> np.ndarray:
    """3x3 map from original to resized pixel centres."""
    return np.array(
        [[factor_x, 0, factor_x / 2 - 0.5], [0, factor_y, factor_y / 2 - 0.5], [0, 0, 1]]
    )


def _tensor(grey: np.ndarray, factor: float, frame: bool):
    """Doubled-angle gradient (gx^2 - gy^2, 2 gx gy) of a (H, W) image resized by ``factor``.

    With ``frame`` the image is padded with black first and the tensor keeps the pad, so
    the image's frame is a whole edge. Returns the (h, w, 2) float32 tensor and the 3x3 map
    from original pixels to tensor pixels.
    """
    size = (max(2, round(grey.shape[1] * factor)), max(2, round(grey.shape[0] * factor)))
    small = cv2.resize(np.asarray(grey, np.float32), size, interpolation=cv2.INTER_AREA)
    pad = int(4 * SIGMA) + 2
    border = cv2.BORDER_CONSTANT if frame else cv2.BORDER_REFLECT
    smooth = cv2.GaussianBlur(cv2.copyMakeBorder(small, *[pad] * 4, border, value=0), (0, 0), SIGMA)
    gx, gy = (cv2.Sobel(smooth, cv2.CV_32F, *order) for order in ((1, 0), (0, 1)))
    keep = slice(None) if frame else slice(pad, -pad)
    D = resize_matrix(size[0] / grey.shape[1], size[1] / grey.shape[0])
    D[:2, 2] += pad if frame else 0
    return np.dstack([gx * gx - gy * gy, 2 * gx * gy])[keep, keep], D


def orientation_field(grey: np.ndarray) -> np.ndarray:
    """(H, W, 2) float32 orientation field of a (H, W) image at its own resolution, as the
    levels compare them."""
    tensor, _ = _tensor(grey, 1.0, frame=False)
    return _Level.field(tensor, 1.0)


def _tensors(grey0, grey1, side: int, ratio: float, frames):
    """Both tensors, image 1 resized to ``side`` (never up) and image 0 to its pixel size."""
    factor1 = min(1.0, side / max(grey1.shape))
    return [
        _tensor(*args)
        for args in zip((grey0, grey1), (factor1 * ratio, factor1), frames, strict=True)
    ]


def _parabola(left: float, centre: float, right: float) -> float:
    """Sub-sample offset of the vertex of the parabola through three samples."""
    curvature = left - 2 * centre + right
    return 0.0 if curvature >= 0 else 0.5 * (left - right) / curvature


class _Level:
    """Both fields at one resolution, image 1's spectrum cached.

    ``D0``, ``D1`` map original pixels to this level's pixels. With ``margin`` None the
    correlation canvas is twice image 1 (any translation); otherwise it is image 1's frame
    plus ``margin`` (translations near a prediction only).
    """

    def __init__(self, tensors, factor: float, margin: int | None):
        self.z0, self.z1 = (self.field(tensor, factor) for tensor, _ in tensors)
        self.D0, self.D1 = (
            resize_matrix(z.shape[1] / t.shape[1], z.shape[0] / t.shape[0]) @ D
            for z, (t, D) in zip((self.z0, self.z1), tensors, strict=True)
        )
        self.D0_inverse, self.D1_inverse = np.linalg.inv(self.D0), np.linalg.inv(self.D1)
        h1, w1 = self.z1.shape[:2]
        pad = max(h1, w1) if margin is None else margin
        self.offset = pad // 2 if margin is None else margin  # image 1's origin in the canvas
        self.size = (cv2.getOptimalDFTSize(w1 + pad), cv2.getOptimalDFTSize(h1 + pad))
        canvas = np.zeros((self.size[1], self.size[0], 2), np.float32)
        canvas[self.offset : self.offset + h1, self.offset : self.offset + w1] = self.z1
        self.spectrum1 = cv2.dft(canvas)
        self.energy0, self.energy1 = (cv2.norm(z) ** 2 for z in (self.z0, self.z1))
        self.pivot0 = np.array([self.z0.shape[1] - 1, self.z0.shape[0] - 1, 2.0]) / 2

    @staticmethod
    def field(tensor: np.ndarray, factor: float) -> np.ndarray:
        """(h, w, 2) float32: the tensor area-resized by ``factor``, smoothed, its magnitude
        raised to WEIGHT_POWER."""
        size = (max(2, round(tensor.shape[1] * factor)), max(2, round(tensor.shape[0] * factor)))
        small = cv2.GaussianBlur(cv2.resize(tensor, size, interpolation=cv2.INTER_AREA), (0, 0), 1)
        magnitude = np.sqrt(small[..., 0] ** 2 + small[..., 1] ** 2)
        return small / (magnitude ** (1 - WEIGHT_POWER) + 1e-4)[..., None]

    def _warp(self, field: np.ndarray, M: np.ndarray) -> np.ndarray:
        """``field`` warped by 3x3 ``M`` onto a zero canvas, interpolated only inside the
        bounding box of its image."""
        h, w = field.shape[:2]
        corners = np.array([[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1]]) @ M[:2].T
        x0, y0 = np.maximum(np.floor(corners.min(0)).astype(int) - 1, 0)
        x1, y1 = np.minimum(np.ceil(corners.max(0)).astype(int) + 2, self.size)
        canvas = np.zeros((self.size[1], self.size[0], 2), np.float32)
        if x1 > x0 and y1 > y0:
            shifted = M[:2] - [[0, 0, x0], [0, 0, y0]]
            canvas[y0:y1, x0:x1] = cv2.warpAffine(field, shifted, (int(x1 - x0), int(y1 - y0)))
        return canvas

    def evaluate(self, angle: float, scale: float, target=None):
        """(score, 3x3 original-pixel matrix) for this rotation (degrees) and scale (level
        pixels); the translation is the correlation peak, anywhere (``target`` None) or
        within SEARCH_RADIUS of putting image 0's centre on ``target`` (image-1 pixels)."""
        W, H = self.size
        centre = np.array([W // 2, H // 2], np.float64)
        c, s = np.cos(np.radians(angle)), np.sin(np.radians(angle))
        M = np.eye(3)
        M[:2, :2] = scale * np.array([[c, -s], [s, c]])
        M[:2, 2] = centre - M[:2, :2] @ self.pivot0[:2]
        c2, s2 = c * c - s * s, 2 * s * c  # the field's values turn twice as fast
        turned = cv2.transform(self.z0, np.array([[c2, -s2], [s2, c2]], np.float32))
        product = cv2.mulSpectrums(self.spectrum1, cv2.dft(self._warp(turned, M)), 0, conjB=True)
        correlation = cv2.extractChannel(cv2.idft(product, flags=cv2.DFT_SCALE), 0)
        if target is None:
            _, _, _, (x, y) = cv2.minMaxLoc(correlation)
        else:
            predicted = np.round((self.D1 @ [*target, 1])[:2] + self.offset - centre).astype(int)
            near = np.arange(-SEARCH_RADIUS, SEARCH_RADIUS + 1)
            xs, ys = (near + p for p in predicted)
            window = correlation[np.ix_(ys % H, xs % W)]
            j, i = np.unravel_index(int(np.argmax(window)), window.shape)
            x, y = int(xs[i]) % W, int(ys[j]) % H
        peak = correlation[y, x]
        dx = _parabola(correlation[y, x - 1], peak, correlation[y, (x + 1) % W])
        dy = _parabola(correlation[y - 1, x], peak, correlation[(y + 1) % H, x])
        M[:2, 2] += (np.array([x + dx, y + dy]) + centre) % [W, H] - centre - self.offset
        score = float(peak) / (scale * np.sqrt(self.energy0 * self.energy1) + 1e-12)
        return score, self.D1_inverse @ M @ self.D0


def _around(level: _Level, angle, scale, target, steps, u: float, v: float):
    """(score, matrix) u angle steps and v log-scale steps from (angle, scale)."""
    return level.evaluate(angle + u * steps[0], scale * np.exp(v * steps[1]), target)


def _refine(level: _Level, matrix: np.ndarray, steps):
    """(score, matrix) refined from ``matrix`` at ``level``: for each (angle step, log-scale
    step), the best of the point, its four neighbours and the vertex of the parabolas
    through them, the translation re-found near where ``matrix`` puts image 0's centre."""
    for angle_step, log_step in steps:
        M = level.D1 @ matrix @ level.D0_inverse
        angle = np.degrees(np.arctan2(M[1, 0], M[0, 0]))
        scale = np.sqrt(abs(np.linalg.det(M[:2, :2])))
        target = (matrix @ level.D0_inverse @ level.pivot0)[:2]
        at = partial(_around, level, angle, scale, target, (angle_step, log_step))
        samples = [at(0, 0), at(-1, 0), at(1, 0), at(0, -1), at(0, 1)]
        u, v = (
            np.clip(_parabola(samples[i][0], samples[0][0], samples[i + 1][0]), -1, 1)
            for i in (1, 3)
        )
        score, matrix = max([*samples, at(u, v)], key=lambda sample: sample[0])
    return score, matrix


def _exhaustive(level: _Level, ratio: float):
    """CANDIDATES best (score, matrix) of the coarse grid, at most one per grid
    neighbourhood (one angle and one scale step); scales are relative to ``ratio``."""
    angles = np.arange(0.0, 360.0, COARSE_ANGLE_STEP)
    low = min(SCALE_RANGE[0], SCALE_RANGE[0] / ratio)
    high = max(SCALE_RANGE[1], SCALE_RANGE[1] / ratio)
    scales = np.geomspace(low, high, int(np.ceil(np.log(high / low) / COARSE_SCALE_STEP)) + 1)
    grid = [[level.evaluate(a, s) for s in scales] for a in angles]
    surface = np.array([[score for score, _ in row] for row in grid])
    found = []
    for _ in range(min(CANDIDATES, surface.size)):
        i, j = np.unravel_index(int(np.argmax(surface)), surface.shape)
        found.append((surface[i, j], grid[i][j][1]))
        rows = np.arange(i - 1, i + 2) % len(angles)
        surface[np.ix_(rows, np.arange(max(0, j - 1), min(len(scales), j + 2)))] = -np.inf
    return [item for item in found if np.isfinite(item[0])]


def _distinct(found, count: int, shape0):
    """The ``count`` best of ``found``, dropping any within DISTINCT_PX of a better one."""
    kept = []
    for item in sorted(found, key=lambda f: -f[0]):
        apart = (corner_error(item[1], other, shape0[1], shape0[0]) for _, other in kept)
        if all(distance > DISTINCT_PX for distance in apart):
            kept.append(item)
    return kept[:count]


def global_alignment(grey0: np.ndarray, grey1: np.ndarray, k: int = 3) -> list[AlignmentHypothesis]:
    """The ``k`` best distinct similarities from image 0 (moving) to image 1 (fixed).

    Args:
        grey0, grey1: (H0, W0), (H1, W1) float32 images in [0, 1], original resolution.
        k: number of hypotheses.

    Returns:
        Up to ``k`` hypotheses, best (highest score) first, any two more than DISTINCT_PX
        apart at image 0's corners. A best score under about 0.15, or barely above the
        second's, means no confident alignment (see AlignmentHypothesis.score).
    """
    if grey0.ndim != 2 or grey1.ndim != 2:
        raise ValueError(f"expected 2-D grey images, got shapes {grey0.shape}, {grey1.shape}")
    ratio = np.sqrt(grey1.size / grey0.size)  # image 0 -> 1 scale if they show the same ground
    frames = (_is_canvas(grey1), _is_canvas(grey0))  # keep image 0's frame if 1 is a canvas
    tensors = _tensors(grey0, grey1, LEVEL_SIDES[-1], ratio, frames)
    full = min(1.0, LEVEL_SIDES[-1] / max(grey1.shape))
    coarse, middle, fine = (
        _Level(tensors, min(1.0, side / max(grey1.shape)) / full, margin)
        for side, margin in zip(LEVEL_SIDES, (None, MARGIN, MARGIN), strict=True)
    )
    step, log_step = COARSE_ANGLE_STEP / 2, COARSE_SCALE_STEP / 2
    found = _exhaustive(coarse, ratio)
    found = [_refine(middle, m, [(step, log_step), (step / 2, log_step / 2)]) for _, m in found]
    found = _distinct(found, max(k, FINALISTS), grey0.shape)
    steps = [(step / 4, log_step / 4), (step / 8, log_step / 8)]
    found = _distinct([_refine(fine, m, steps) for _, m in found], k, grey0.shape)
    if max(grey1.shape) > LEVEL_SIDES[-1]:
        polish = _Level(_tensors(grey0, grey1, POLISH_SIDE, ratio, frames), 1.0, MARGIN)
        steps = [(step / 16, log_step / 16)]
        found = _distinct([_refine(polish, m, steps) for _, m in found], k, grey0.shape)
    return [
        AlignmentHypothesis(
            matrix,
            float(score),
            float(np.degrees(np.arctan2(matrix[1, 0], matrix[0, 0]))),
            float(np.sqrt(abs(np.linalg.det(matrix[:2, :2])))),
        )
        for score, matrix in found
    ]
