"""Data source (i): one image and a random homography of it (paper supplement sampling)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from matchers.imageio import load_image

from .pair import TrainPair, inside


@dataclass(frozen=True)
class HomographyConfig:
    """Ranges of the random homography, in the paper's terms (supplement)."""

    rotation_deg: float = 180.0  # rotation uniform in +-this
    translation: float = 0.25  # shift uniform in +-this fraction of the crop size, per axis
    scale: tuple[float, float] = (0.5, 2.0)  # zoom, log-uniform in this range
    skew: float = 0.1  # shear uniform in +-this
    perspective: float = 0.5  # left-right and up-down perspective uniform in +-this
    min_overlap: float = 0.2  # resample until this fraction of image 0 lands in image 1
    context: tuple[float, float] = (1.0, 1.6)  # source's shorter side / crop size, uniform


def sample_homography(rng: np.random.Generator, size: int, conf: HomographyConfig) -> np.ndarray:
    """3x3 H mapping pixels of a size x size crop to pixels of its warped copy.

    Composed in coordinates centred on the crop and scaled to [-1, 1]:
    translation * rotation * scale * skew * perspective. Draws where a corner would reach
    the horizon (w < 0.2) are redrawn.
    """
    while True:
        angle = math.radians(rng.uniform(-conf.rotation_deg, conf.rotation_deg))
        zoom = math.exp(rng.uniform(math.log(conf.scale[0]), math.log(conf.scale[1])))
        tx, ty = rng.uniform(-conf.translation, conf.translation, 2) * 2.0
        shear = rng.uniform(-conf.skew, conf.skew)
        px, py = rng.uniform(-conf.perspective, conf.perspective, 2)
        cos, sin = math.cos(angle), math.sin(angle)
        similarity = np.array([[cos, -sin, tx], [sin, cos, ty], [0, 0, 1]]) @ np.diag(
            [zoom, zoom, 1.0]
        )
        projective = np.array([[1, shear, 0], [0, 1, 0], [px, py, 1]])
        normalised = similarity @ projective
        corners = np.array([[-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], float)
        if (corners @ normalised[2]).min() >= 0.2:
            break
    half = (size - 1) / 2
    to_unit = np.array([[1 / half, 0, -1], [0, 1 / half, -1], [0, 0, 1]])
    return np.linalg.inv(to_unit) @ normalised @ to_unit


def apply_homography(H: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(..., 2) points mapped by H."""
    homogeneous = points @ H[:, :2].T + H[:, 2]
    return homogeneous[..., :2] / homogeneous[..., 2:]


def pixel_grid(height: int, width: int) -> np.ndarray:
    """(H, W, 2) float (x, y) of every pixel."""
    ys, xs = np.mgrid[0:height, 0:width]
    return np.stack([xs, ys], -1).astype(np.float64)


def homography_pair(
    image: np.ndarray,
    rng: np.random.Generator,
    size: int,
    conf: HomographyConfig,
    partner: np.ndarray | None = None,
) -> TrainPair:
    """A size x size crop of ``image`` (image 0, the source) and the same view seen through a
    random homography (image 1, the target), with exact flows both ways. Image 1 is warped
    from ``partner`` when given: an image pixel-aligned with ``image`` (same size, another
    modality), so the flows hold up to the pair's own alignment."""
    height, width = image.shape[:2]
    partner = image if partner is None else partner
    if partner.shape[:2] != (height, width):
        raise ValueError(f"partner of size {partner.shape[:2]} for an image of {(height, width)}")
    factor = size * rng.uniform(*conf.context) / min(height, width)
    shape = (max(size, round(width * factor)), max(size, round(height * factor)))
    interpolation = cv2.INTER_AREA if factor < 1 else cv2.INTER_LINEAR
    resized = cv2.resize(image, shape, interpolation=interpolation)
    warped = (
        resized if partner is image else cv2.resize(partner, shape, interpolation=interpolation)
    )
    rh, rw = resized.shape[:2]
    ox, oy = rng.integers(0, rw - size + 1), rng.integers(0, rh - size + 1)
    image0 = np.ascontiguousarray(resized[oy : oy + size, ox : ox + size])
    grid = pixel_grid(size, size)
    for _ in range(20):
        H = sample_homography(rng, size, conf)
        flow0 = inside(apply_homography(H, grid).astype(np.float32), (size, size))
        if np.isfinite(flow0[..., 0]).mean() >= conf.min_overlap:
            break
    crop_to_source = np.array([[1, 0, ox], [0, 1, oy], [0, 0, 1]], float)
    source_to_1 = H @ np.linalg.inv(crop_to_source)
    image1 = cv2.warpPerspective(warped, source_to_1, (size, size), flags=cv2.INTER_LINEAR)
    H_inv = np.linalg.inv(H)
    flow1 = inside(apply_homography(H_inv, grid).astype(np.float32), (size, size))
    in_source = apply_homography(np.linalg.inv(source_to_1), grid)
    valid1 = (
        (in_source[..., 0] >= 0)
        & (in_source[..., 0] <= rw - 1)
        & (in_source[..., 1] >= 0)
        & (in_source[..., 1] <= rh - 1)
    )
    return TrainPair(image0, image1, flow0, flow1, "homography", valid1=valid1)


class HomographySource:
    """Random single images (RGB) from a list of files, each turned into a warped pair."""

    name = "homography"

    def __init__(self, paths: list[Path], size: int, conf: HomographyConfig | None = None):
        if not paths:
            raise ValueError("the homography source needs at least one image")
        self.paths, self.size, self.conf = list(paths), size, conf or HomographyConfig()

    def sample(self, rng: np.random.Generator) -> TrainPair:
        path = self.paths[rng.integers(len(self.paths))]
        return homography_pair(load_image(path).rgb, rng, self.size, self.conf)
