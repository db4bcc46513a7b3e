"""Learning-free global similarity alignment of two images of different modalities.

The similarity measure is the polarity-blind gradient-orientation field of
``bench/gt_consistency.py``: the doubled-angle gradient (gx + i gy)^2, smoothed, weighted by
the square root of its magnitude. Two images of one scene under different modalities share
where their edges are and how they run, not their sign or contrast, and this field keeps
exactly that. Correlating the fields (the real part of sum(z1 * conj(z0))) scores an
alignment; FFTs give it for every translation at once (the idea of FFT normalised-gradient
-field alignment, arXiv 2110.10156).

Coarse to fine on a pyramid of the field (built from the fine level, so that fine texture
survives as coherent orientation at the coarse levels): an exhaustive search over rotation
(all 360 degrees) and scale (0.5-2 around the images' area ratio) with FFT translation at the
coarse level, then a pattern search on rotation and scale, with the translation re-found by
FFT near its prediction, at each finer level for the best candidates.

Image 0 is the moving image, image 1 the fixed one. Matrices map image-0 pixels to image-1
pixels, (x, y), (0, 0) the centre of the top-left pixel (OpenCV).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

FINE_SIDE = 256  # longest side of image 1 at the finest level (never upsampled)
LEVEL_SIDES = (64, 128)  # longest sides of image 1 at the coarse and middle levels
SIGMA = 1.0  # gradient smoothing at the finest level, pixels
COARSE_ANGLE_STEP = 8.0  # degrees between the rotations of the exhaustive search
SCALE_RANGE = (0.5, 2.0)  # relative scale searched, around the images' area ratio
COARSE_SCALES = 7  # scales of the exhaustive search, log-spaced over SCALE_RANGE
CANDIDATES = 12  # coarse optima carried to the middle level
FINALISTS = 4  # middle-level optima carried to the finest level (at least k)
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
        score: cosine similarity of the two orientation fields over image 1's frame, in
            [-1, 1]: about 0 for unrelated images, higher is better.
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


def _tensor(grey: np.ndarray, frame: bool) -> np.ndarray:
    """(H, W, 2) float32 doubled-angle gradient (gx^2 - gy^2, 2 gx gy) of a (H, W) image;
    with ``frame`` the image is padded with black first, so its frame is an edge."""
    pad = int(4 * SIGMA) + 2
    border = cv2.BORDER_CONSTANT if frame else cv2.BORDER_REFLECT
    padded = cv2.copyMakeBorder(grey, pad, pad, pad, pad, border, value=0)
    smooth = cv2.GaussianBlur(padded, (0, 0), SIGMA)
    gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0)[pad:-pad, pad:-pad]
    gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1)[pad:-pad, pad:-pad]
    return np.dstack([gx * gx - gy * gy, 2 * gx * gy])


def _field(tensor: np.ndarray, factor: float) -> np.ndarray:
    """(h, w, 2) float32 field: the tensor area-resized by ``factor``, smoothed, and
    weighted by the square root of its magnitude."""
    h, w = tensor.shape[:2]
    size = (max(2, round(w * factor)), max(2, round(h * factor)))
    small = cv2.resize(tensor, size, interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), 1.0)
    magnitude = np.sqrt(small[..., 0] ** 2 + small[..., 1] ** 2)
    return small / (np.sqrt(magnitude) + 1e-4)[..., None]


def _resize_matrix(factor_x: float, factor_y: float) -> np.ndarray:
    """3x3 map from original to resized pixel centres."""
    return np.array(
        [[factor_x, 0, 0.5 * factor_x - 0.5], [0, factor_y, 0.5 * factor_y - 0.5], [0, 0, 1.0]]
    )


def _similarity(angle_deg: float, scale: float, pivot0, pivot1) -> np.ndarray:
    """3x3 similarity rotating and scaling about ``pivot0`` and moving it to ``pivot1``."""
    c, s = np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))
    A = scale * np.array([[c, -s], [s, c]])
    M = np.eye(3)
    M[:2, :2], M[:2, 2] = A, np.asarray(pivot1) - A @ np.asarray(pivot0)
    return M


def _parabola(left: float, centre: float, right: float) -> float:
    """Sub-sample offset of the vertex of the parabola through three samples."""
    curvature = left - 2 * centre + right
    return 0.0 if curvature >= 0 else 0.5 * (left - right) / curvature


class _Level:
    """Both fields at one resolution, image 1's spectrum cached.

    ``D0``, ``D1`` map original pixels to this level's pixels. With ``margin`` None the
    correlation canvas is twice image 1 (any translation, image 0 warped whole); otherwise
    it is image 1's frame plus ``margin`` (translations near a prediction only).
    """

    def __init__(self, tensors, factor: float, shapes, margin: int | None):
        self.z0, self.z1 = (_field(t, factor) for t in tensors)
        self.D0, self.D1 = (
            _resize_matrix(z.shape[1] / s[1], z.shape[0] / s[0])
            for z, s in zip((self.z0, self.z1), shapes, strict=True)
        )
        h1, w1 = self.z1.shape[:2]
        pad = max(h1, w1) if margin is None else margin
        self.offset = pad // 2 if margin is None else margin  # image 1's origin in the canvas
        self.size = (cv2.getOptimalDFTSize(w1 + pad), cv2.getOptimalDFTSize(h1 + pad))
        canvas = np.zeros((self.size[1], self.size[0], 2), np.float32)
        canvas[self.offset : self.offset + h1, self.offset : self.offset + w1] = self.z1
        self.spectrum1 = cv2.dft(canvas)
        self.energy1 = cv2.norm(self.z1) ** 2
        self.pivot0 = np.array([self.z0.shape[1] - 1, self.z0.shape[0] - 1]) / 2

    def evaluate(self, angle: float, scale: float, target=None):
        """(score, 3x3 original-pixel matrix) for this rotation and scale; the translation
        is the correlation peak, anywhere (``target`` None) or within SEARCH_RADIUS of
        where ``target`` (an original image-1 point) puts image 0's centre."""
        W, H = self.size
        centre = np.array([W // 2, H // 2], np.float64)
        M = _similarity(angle, scale, self.pivot0, centre)
        turn = np.exp(2j * np.radians(angle))  # the field's values turn twice as fast
        turned = cv2.transform(
            self.z0, np.array([[turn.real, -turn.imag], [turn.imag, turn.real]], np.float32)
        )
        warped = cv2.warpAffine(turned, M[:2], (W, H))
        product = cv2.mulSpectrums(self.spectrum1, cv2.dft(warped), 0, conjB=True)
        correlation = cv2.extractChannel(cv2.idft(product, flags=cv2.DFT_SCALE), 0)
        if target is None:
            _, _, _, (x, y) = cv2.minMaxLoc(correlation)
        else:
            predicted = (self.D1 @ [*target, 1.0])[:2] + self.offset - centre
            xs = np.arange(-SEARCH_RADIUS, SEARCH_RADIUS + 1) + int(round(predicted[0]))
            ys = np.arange(-SEARCH_RADIUS, SEARCH_RADIUS + 1) + int(round(predicted[1]))
            window = correlation[np.ix_(ys % H, xs % W)]
            j, i = np.unravel_index(int(np.argmax(window)), window.shape)
            x, y = int(xs[i]) % W, int(ys[j]) % H
        peak = correlation[y, x]
        dx = _parabola(correlation[y, x - 1], peak, correlation[y, (x + 1) % W])
        dy = _parabola(correlation[y - 1, x], peak, correlation[(y + 1) % H, x])
        shift = (np.array([x + dx, y + dy]) + centre) % [W, H] - centre - self.offset
        M[:2, 2] += shift
        energy0 = cv2.norm(warped) ** 2
        score = float(peak) / (np.sqrt(energy0 * self.energy1) + 1e-12)
        return score, np.linalg.inv(self.D1) @ M @ self.D0


def _refine(level: _Level, found, steps):
    """Refine ``found`` = (score, angle, relative scale, matrix) at ``level``: for each
    (angle step, log-scale step), sample both neighbours on each axis and keep the best of
    the samples and of the parabola vertex."""
    _, angle, scale, matrix = found
    for angle_step, log_step in steps:
        target = _centre_image(matrix, level)
        best = (*level.evaluate(angle, scale, target), angle, scale)
        vertex = []
        for d_angle, d_log in ((angle_step, 0.0), (0.0, log_step)):
            side = [
                (*level.evaluate(angle + sign * d_angle, scale * np.exp(sign * d_log), target),
                 angle + sign * d_angle, scale * np.exp(sign * d_log))
                for sign in (-1, 1)
            ]
            offset = np.clip(_parabola(side[0][0], best[0], side[1][0]), -1, 1)
            vertex.append(offset)
            best = max([best, *side], key=lambda trial: trial[0])
        trial_angle = angle + vertex[0] * angle_step
        trial_scale = scale * np.exp(vertex[1] * log_step)
        trial = (*level.evaluate(trial_angle, trial_scale, target), trial_angle, trial_scale)
        score, matrix, angle, scale = max(best, trial, key=lambda trial: trial[0])
    return score, angle, scale, matrix


def _centre_image(matrix: np.ndarray, level: _Level) -> np.ndarray:
    """Where ``matrix`` puts image 0's centre (the level's pivot), in original image-1 px."""
    centre0 = np.linalg.inv(level.D0) @ [*level.pivot0, 1.0]
    return (matrix @ centre0)[:2]


def _corners_apart(a: np.ndarray, b: np.ndarray, width: int, height: int) -> float:
    corners = np.array([[0, 0, 1], [width, 0, 1], [0, height, 1], [width, height, 1]], float)
    return float(np.mean(np.linalg.norm((corners @ (a - b).T)[:, :2], axis=1)))


def global_alignment(grey0: np.ndarray, grey1: np.ndarray, k: int = 3) -> list[AlignmentHypothesis]:
    """The ``k`` best distinct similarities from image 0 (moving) to image 1 (fixed).

    Args:
        grey0, grey1: (H0, W0), (H1, W1) float32 images in [0, 1], original resolution.
        k: number of hypotheses.

    Returns:
        Up to ``k`` hypotheses, best (highest score) first, any two more than DISTINCT_PX
        apart at image 0's corners.
    """
    shapes = (grey0.shape[:2], grey1.shape[:2])
    ratio = np.sqrt(grey1.size / grey0.size)  # image 0 -> 1 scale if they show the same ground
    factor1 = min(1.0, FINE_SIDE / max(shapes[1]))
    factors = (factor1 * ratio, factor1)
    frames = (_is_canvas(grey1), _is_canvas(grey0))
    tensors = []
    for grey, shape, factor, frame in zip((grey0, grey1), shapes, factors, frames, strict=True):
        size = (max(2, round(shape[1] * factor)), max(2, round(shape[0] * factor)))
        small = cv2.resize(np.asarray(grey, np.float32), size, interpolation=cv2.INTER_AREA)
        tensors.append(_tensor(small, frame))
    levels = [
        _Level(tensors, min(1.0, side / max(shapes[1])) / factor1, shapes, margin)
        for side, margin in zip((*LEVEL_SIDES, FINE_SIDE), (None, MARGIN, MARGIN), strict=True)
    ]
    found = _exhaustive(levels[0])
    step = COARSE_ANGLE_STEP / 2
    log_step = np.log(SCALE_RANGE[1] / SCALE_RANGE[0]) / (COARSE_SCALES - 1) / 2
    middle = [
        _refine(levels[1], f, [(step, log_step), (step / 2, log_step / 2)]) for f in found
    ]
    middle = _distinct(middle, max(k, FINALISTS), shapes[0])
    fine = [
        _refine(levels[2], f, [(step / 4, log_step / 4), (step / 8, log_step / 8)])
        for f in middle
    ]
    return [
        AlignmentHypothesis(
            matrix,
            float(score),
            float(np.degrees(np.arctan2(matrix[1, 0], matrix[0, 0]))),
            float(np.sqrt(abs(np.linalg.det(matrix[:2, :2])))),
        )
        for score, _, _, matrix in _distinct(fine, k, shapes[0])
    ]


def _exhaustive(level: _Level):
    """CANDIDATES best (score, angle, relative scale, matrix) of the coarse grid, at most
    one per grid neighbourhood (one angle and one scale step)."""
    angles = np.arange(0.0, 360.0, COARSE_ANGLE_STEP)
    scales = np.geomspace(*SCALE_RANGE, COARSE_SCALES)
    grid = [[level.evaluate(a, s) for s in scales] for a in angles]
    surface = np.array([[score for score, _ in row] for row in grid])
    found = []
    for _ in range(CANDIDATES):
        i, j = np.unravel_index(int(np.argmax(surface)), surface.shape)
        if not np.isfinite(surface[i, j]):
            break
        found.append((surface[i, j], angles[i], scales[j], grid[i][j][1]))
        rows = np.arange(i - 1, i + 2) % len(angles)
        surface[np.ix_(rows, np.arange(max(0, j - 1), min(len(scales), j + 2)))] = -np.inf
    return found


def _distinct(found, count: int, shape0):
    """The ``count`` best of ``found``, dropping any within DISTINCT_PX of a better one."""
    kept = []
    for item in sorted(found, key=lambda f: -f[0]):
        if all(_corners_apart(item[3], other[3], shape0[1], shape0[0]) > DISTINCT_PX
               for other in kept):
            kept.append(item)
    return kept[:count]
