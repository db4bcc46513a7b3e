"""Synthetic test images."""

import cv2
import numpy as np


def textured_image(height: int = 240, width: int = 320, seed: int = 0) -> np.ndarray:
    """(H, W, 3) uint8 RGB with blobs, lines and corners at several scales."""
    rng = np.random.default_rng(seed)
    image = np.zeros((height, width, 3), np.uint8)
    for _ in range(60):
        colour = tuple(int(c) for c in rng.integers(40, 255, 3))
        centre = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        if rng.random() < 0.5:
            cv2.circle(image, centre, int(rng.integers(3, 25)), colour, -1)
        else:
            corner = (
                centre[0] + int(rng.integers(-40, 40)),
                centre[1] + int(rng.integers(-40, 40)),
            )
            cv2.rectangle(image, centre, corner, colour, -1)
    noise = rng.normal(0, 12, image.shape)
    return np.clip(cv2.GaussianBlur(image, (3, 3), 0) + noise, 0, 255).astype(np.uint8)
