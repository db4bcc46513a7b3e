"""How well image 0, warped by a given transform, lines up with image 1, across modalities.

The measure is stage 1's (``global_align``): the polarity-blind gradient-orientation field,
compared by cosine. Here any planar warp (similarity, affine, homography) is scored directly,
without a search, so the verification can compare a matching's fit with the global
alignment's hypothesis on one scale: both warps are scored by this one function.

Image 0 is resampled into image 1's frame at a reduced resolution; its frame (where the warp
runs out of image) is an edge that neither image has, so a band around it is left out. The
numerator sums over the overlap, image 1's energy over its whole frame: a warp that covers
little of image 1 cannot score high.
"""

from __future__ import annotations

import cv2
import numpy as np

from .global_align import orientation_field, resize_matrix

SIDE = 256  # longest side of image 1 at which warps are scored
FRAME_BAND = 5  # level pixels left out around the warped image's frame


def warp_score(grey0: np.ndarray, grey1: np.ndarray, matrix: np.ndarray) -> float:
    """Cosine similarity in [-1, 1] of image 1's orientation field and image 0's, warped by
    the 3x3 ``matrix`` (image-0 pixels to image-1 pixels), over image 1's frame.

    Args:
        grey0, grey1: (H0, W0), (H1, W1) float32 images in [0, 1].
        matrix: a planar transform; a singular or non-finite one scores 0.
    """
    matrix = np.asarray(matrix, np.float64)
    if not np.all(np.isfinite(matrix)) or abs(np.linalg.det(matrix)) < 1e-12:
        return 0.0
    factor1 = min(1.0, SIDE / max(grey1.shape))
    size1 = (max(2, round(grey1.shape[1] * factor1)), max(2, round(grey1.shape[0] * factor1)))
    small1 = cv2.resize(np.asarray(grey1, np.float32), size1, interpolation=cv2.INTER_AREA)
    # image 0 area-reduced to about the level's pixel size first, so the warp does not alias
    scale = np.sqrt(abs(np.linalg.det(matrix[:2, :2]) / max(matrix[2, 2] ** 2, 1e-12)))
    factor0 = float(np.clip(factor1 * scale, 1e-3, 1.0))
    size0 = (max(2, round(grey0.shape[1] * factor0)), max(2, round(grey0.shape[0] * factor0)))
    small0 = cv2.resize(np.asarray(grey0, np.float32), size0, interpolation=cv2.INTER_AREA)
    D0 = resize_matrix(size0[0] / grey0.shape[1], size0[1] / grey0.shape[0])
    D1 = resize_matrix(size1[0] / grey1.shape[1], size1[1] / grey1.shape[0])
    M = D1 @ matrix @ np.linalg.inv(D0)
    warped = cv2.warpPerspective(small0, M, size1, flags=cv2.INTER_LINEAR)
    inside = cv2.warpPerspective(np.ones_like(small0), M, size1, flags=cv2.INTER_NEAREST)
    band = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * FRAME_BAND + 1,) * 2)
    overlap = cv2.erode(inside, band, borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
    if not overlap.any():
        return 0.0
    z0, z1 = orientation_field(warped), orientation_field(small1)
    numerator = float(np.sum(z0[overlap] * z1[overlap]))
    energy0, energy1 = float(np.sum(z0[overlap] ** 2)), float(np.sum(z1**2))
    return numerator / (np.sqrt(energy0 * energy1) + 1e-12)
