"""One training pair with dense ground truth, the unit every data source produces."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class TrainPair:
    """Two equally sized images and where each pixel of one lands in the other.

    Coordinates are pixels, (x, y), (0, 0) the centre of the top-left pixel. Image 0 is
    the source, image 1 the target.

    Attributes:
        image0, image1: (H, W, 3) uint8 RGB.
        flow0: (H, W, 2) float32, the image-1 position of every image-0 pixel, NaN where
            there is no ground truth (outside, occluded, not tracked).
        flow1: (H, W, 2) float32, the same from image 1 to image 0.
        source: name of the data source that made it.
        depth1: optional (H, W) float32 depth of image 1 (0 = unknown), for stimuli that
            render geometry.
        valid1: optional (H, W) bool, pixels of image 1 that show content (False on the
            black border of a warp).
    """

    image0: np.ndarray
    image1: np.ndarray
    flow0: np.ndarray
    flow1: np.ndarray
    source: str
    depth1: np.ndarray | None = None
    valid1: np.ndarray | None = None

    def swapped(self) -> TrainPair:
        """The same pair with the roles of the images exchanged (depth1/valid1 dropped)."""
        return TrainPair(self.image1, self.image0, self.flow1, self.flow0, self.source)

    def matches(self, step: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) image-0 pixels with ground truth on a grid of ``step`` and their image-1
        positions."""
        ys, xs = np.mgrid[0 : self.flow0.shape[0] : step, 0 : self.flow0.shape[1] : step]
        targets = self.flow0[ys, xs]
        keep = np.isfinite(targets).all(axis=-1)
        return np.stack([xs[keep], ys[keep]], 1).astype(np.float32), targets[keep]


def points_flow(points: np.ndarray, targets: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A NaN (H, W, 2) flow holding sparse matches: each point's nearest pixel gets its
    target moved by the same sub-pixel amount (a local translation)."""
    flow = np.full((*shape, 2), np.nan, np.float32)
    pixel = np.round(points).astype(np.int64)
    inside = (pixel[:, 0] >= 0) & (pixel[:, 0] < shape[1]) & (pixel[:, 1] >= 0)
    inside &= pixel[:, 1] < shape[0]
    pixel, points, targets = pixel[inside], points[inside], targets[inside]
    flow[pixel[:, 1], pixel[:, 0]] = targets + (pixel - points)
    return flow


def inside(flow: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """``flow`` with targets outside an image of ``shape`` (H, W) set to NaN."""
    out = flow.copy()
    x, y = flow[..., 0], flow[..., 1]
    outside = ~((x >= -0.5) & (x < shape[1] - 0.5) & (y >= -0.5) & (y < shape[0] - 0.5))
    out[outside] = np.nan
    return out
