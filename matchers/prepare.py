"""Image preparation, in one place: the file suffixes we read, grey and RGB conversion,
and the resize policy (matchers work on a copy whose longest edge is bounded).

Coordinates found on the resized copy go back to original pixels in exactly one
place, ``Resized.to_original``. With (0, 0) the centre of the top-left pixel, a
pixel centre x on the resized copy sits at (x + 0.5) / s - 0.5 in the original,
s = new width / old width (per axis, so a stretch to a fixed size also works).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp")  # lower case


def to_grey(image: np.ndarray) -> np.ndarray:
    """(H, W) grey from (H, W) grey, (H, W, 3) RGB or (H, W, 4) RGBA, same dtype (ITU-R
    BT.601 weights, as OpenCV)."""
    image = np.asarray(image)
    if image.ndim == 2:
        return image
    return cv2.cvtColor(np.ascontiguousarray(image[..., :3]), cv2.COLOR_RGB2GRAY)


def as_rgb(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) from a grey, RGB or RGBA array."""
    image = np.asarray(image)
    return np.repeat(image[..., None], 3, axis=2) if image.ndim == 2 else image[..., :3]


@dataclass(frozen=True, eq=False)
class Resized:
    """An image resized for a model, with the scale to map points back.

    Attributes:
        image: the resized (h, w[, C]) array.
        scale: (sx, sy) = (w / W, h / H), resized over original size.
    """

    image: np.ndarray
    scale: tuple[float, float]

    def to_original(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) points on the resized copy -> (N, 2) points in original pixels."""
        factors = np.asarray(self.scale, dtype=np.float64)
        return ((np.asarray(points, np.float64) + 0.5) / factors - 0.5).astype(np.float32)

    def to_resized(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) points in original pixels -> (N, 2) points on the resized copy."""
        factors = np.asarray(self.scale, dtype=np.float64)
        return ((np.asarray(points, np.float64) + 0.5) * factors - 0.5).astype(np.float32)


def target_size(
    width: int, height: int, max_edge: int | None, upscale: bool = False
) -> tuple[int, int]:
    """(w, h) with the longest edge at most ``max_edge`` (exactly ``max_edge`` when
    ``upscale``); None keeps the size."""
    if max_edge is None or (max(width, height) <= max_edge and not upscale):
        return width, height
    factor = max_edge / max(width, height)
    return max(1, round(width * factor)), max(1, round(height * factor))


def resize_to(image: np.ndarray, size: tuple[int, int]) -> Resized:
    """Resize to exactly ``size`` = (w, h): area filter when shrinking, linear otherwise."""
    height, width = image.shape[:2]
    if (width, height) == tuple(size):
        return Resized(image, (1.0, 1.0))
    shrinking = size[0] * size[1] < width * height
    interpolation = cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR
    resized = cv2.resize(image, tuple(int(v) for v in size), interpolation=interpolation)
    return Resized(resized, (size[0] / width, size[1] / height))


def resize_longest_edge(image: np.ndarray, max_edge: int | None) -> Resized:
    """Downscale so the longest edge is at most ``max_edge`` (None: unchanged)."""
    height, width = image.shape[:2]
    return resize_to(image, target_size(width, height, max_edge))
