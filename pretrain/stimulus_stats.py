"""Statistics of a cross-modal appearance change, measured on a pixel-aligned pair (image 0
in one modality, image 1 the same view in another). They compare the two images pixel by
pixel and patch by patch, so they describe the change of appearance, not the geometry, and
they are the same for both images rotated, flipped or cropped alike:

  orientation  where both images have edges (each above its own 75th percentile of gradient
               magnitude), the mean of cos(2 dtheta) between the gradients, weighted by the
               product of their magnitudes: 1 for parallel edges of either polarity, 0 for
               unrelated ones (mean |cos| corrected for chance; the doubled angle is what the
               orientation input layer sees)
  polarity     the same mean of cos(dtheta): +1 same contrast, -1 inverted, 0 unrelated
  inversion    of the 16x16 patches textured in both images, the fraction whose intensities
               correlate negatively: 0 same, 1 inverted, 0.5 unrelated
  magnitude    Pearson correlation of the two gradient-magnitude images: 1 when the edges
               are equally strong in both (of either polarity), 0 unrelated
Both images are blurred with sigma 1 px first, so sensor noise and JPEG blocks count less.
"""

from __future__ import annotations

from collections.abc import Iterable

import cv2
import numpy as np

from matchers.prepare import to_grey

STATISTICS = ("orientation", "polarity", "inversion", "magnitude")
EDGE_QUANTILE = 0.75  # "has an edge": above this quantile of the image's own magnitude
PATCH = 16  # side of the inversion test's patches (px)
MIN_PATCH_STD = 0.01  # a patch is textured above this intensity sd (intensities in [0, 1])


def _gradients(image: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    grey = cv2.GaussianBlur(to_grey(image).astype(np.float32) / 255.0, (0, 0), 1.0)
    gx, gy = cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1)
    return grey, gx, gy


def _patch_correlations(grey0: np.ndarray, grey1: np.ndarray) -> np.ndarray:
    """Pearson correlation of every non-overlapping PATCH x PATCH block textured in both."""
    rows, cols = grey0.shape[0] // PATCH, grey0.shape[1] // PATCH

    def blocks(grey):
        cut = grey[: rows * PATCH, : cols * PATCH].astype(np.float64)
        flat = cut.reshape(rows, PATCH, cols, PATCH).transpose(0, 2, 1, 3).reshape(-1, PATCH**2)
        return flat - flat.mean(1, keepdims=True)

    a, b = blocks(grey0), blocks(grey1)
    sd_a, sd_b = np.sqrt((a * a).mean(1)), np.sqrt((b * b).mean(1))
    textured = (sd_a > MIN_PATCH_STD) & (sd_b > MIN_PATCH_STD)
    return (a * b).mean(1)[textured] / (sd_a * sd_b)[textured]


def pair_statistics(image0: np.ndarray, image1: np.ndarray) -> dict[str, float]:
    """The STATISTICS of one aligned pair ((H, W) grey or (H, W, 3) RGB, equal sizes); NaN
    where a statistic has nothing to measure (no common edges, no textured patch)."""
    if image0.shape[:2] != image1.shape[:2]:
        raise ValueError(f"images of sizes {image0.shape[:2]} and {image1.shape[:2]}")
    grey0, gx0, gy0 = _gradients(image0)
    grey1, gx1, gy1 = _gradients(image1)
    mag0, mag1 = np.hypot(gx0, gy0), np.hypot(gx1, gy1)
    both = (mag0 > max(np.quantile(mag0, EDGE_QUANTILE), 1e-4)) & (
        mag1 > max(np.quantile(mag1, EDGE_QUANTILE), 1e-4)
    )
    dot = (gx0 * gx1 + gy0 * gy1)[both].astype(np.float64)
    weight = (mag0 * mag1)[both].astype(np.float64)
    total = weight.sum()
    nan = float("nan")
    # weight * cos(2 dtheta) = 2 dot^2 / (|g0| |g1|) - |g0| |g1|
    orientation = (2 * dot * dot / weight - weight).sum() / total if total > 0 else nan
    correlations = _patch_correlations(grey0, grey1)
    magnitude = np.corrcoef(mag0.ravel(), mag1.ravel())[0, 1] if mag0.std() * mag1.std() else nan
    return {
        "orientation": float(orientation),
        "polarity": float(dot.sum() / total) if total > 0 else nan,
        "inversion": float((correlations < 0).mean()) if correlations.size else nan,
        "magnitude": float(magnitude),
    }


def summarise(rows: Iterable[dict[str, float]]) -> dict[str, tuple[float, float]]:
    """Per statistic, (mean, sd) over the pairs that measured it."""
    rows = list(rows)
    summary = {}
    for name in STATISTICS:
        values = np.array([row[name] for row in rows], float)
        summary[name] = (float(np.nanmean(values)), float(np.nanstd(values)))
    return summary


def distance(real: dict, synthetic: dict, unit: dict | None = None) -> float:
    """How far the synthetic summary is from the real one: the squared differences of the
    means and of the sds, each in units of the statistic's sd in ``unit`` (a summary;
    default ``real``), summed over the statistics."""
    total = 0.0
    for name in STATISTICS:
        (mean_r, sd_r), (mean_s, sd_s) = real[name], synthetic[name]
        scale = max((unit or real)[name][1], 1e-3)
        total += ((mean_s - mean_r) / scale) ** 2 + ((sd_s - sd_r) / scale) ** 2
    return total


def aligned_crops(
    image0: np.ndarray, image1: np.ndarray, size: int = 224, short_side: int = 288
) -> list[tuple[np.ndarray, np.ndarray]]:
    """An aligned pair at the training scale: both resized to a shorter side of
    ``short_side`` (a crop of ``size`` sees 1.3x its side, the middle of the homography
    source's context range, resampled as it does), then cut into ``size`` x ``size`` crops
    at the start, middle and end of the longer side."""
    if image0.shape[:2] != image1.shape[:2]:
        raise ValueError(f"images of sizes {image0.shape[:2]} and {image1.shape[:2]}")
    height, width = image0.shape[:2]
    factor = short_side / min(height, width)
    shape = (max(size, round(width * factor)), max(size, round(height * factor)))
    interpolation = cv2.INTER_AREA if factor < 1 else cv2.INTER_LINEAR
    resized = [cv2.resize(im, shape, interpolation=interpolation) for im in (image0, image1)]
    spare_x, spare_y = shape[0] - size, shape[1] - size
    steps = sorted({0, spare_x // 2, spare_x} if spare_x >= spare_y else {0, spare_y // 2, spare_y})
    offsets = [(s, spare_y // 2) if spare_x >= spare_y else (spare_x // 2, s) for s in steps]
    return [tuple(im[y : y + size, x : x + size] for im in resized) for x, y in offsets]
