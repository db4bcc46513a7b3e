"""Data source (iii): video pseudo ground truth, the selected pairs of the tracks
pipeline (``pairs.npz``, see ``pretrain.output``) with the frames they came from."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from matchers.imageio import load_image

from .output import read_pairs
from .pair import TrainPair, points_flow


class VideoSource:
    """Frames scaled so the shorter side is the crop size; image 0 cropped at random
    around a tracked point, image 1 cropped around where image 0's tracked points went.
    Ground truth is sparse: only tracked pixels carry a flow."""

    name = "video"

    def __init__(self, pairs_file: Path, frames_folder: Path, size: int, min_matches: int = 50):
        data = np.load(pairs_file)
        names = [str(n) for n in data["frame_names"]]
        self.size, self.min_matches = size, min_matches
        self.pairs = [p for p in read_pairs(pairs_file) if len(p["kpts0"]) >= min_matches]
        if not self.pairs:
            raise ValueError(f"{pairs_file} holds no pair with {min_matches} matches or more")
        used = {f for p in self.pairs for f in p["frames"]}
        self.frames, self.factors = {}, {}
        for index in used:
            image = load_image(frames_folder / names[index]).rgb
            factor = size / min(image.shape[:2])
            self.factors[index] = factor
            self.frames[index] = cv2.resize(
                image,
                (round(image.shape[1] * factor), round(image.shape[0] * factor)),
                interpolation=cv2.INTER_AREA,
            )

    def sample(self, rng: np.random.Generator) -> TrainPair:
        pair = self.pairs[rng.integers(len(self.pairs))]
        if rng.random() < 0.5:  # either direction
            pair = {"frames": pair["frames"][::-1], "kpts0": pair["kpts1"], "kpts1": pair["kpts0"]}
        f0, f1 = pair["frames"]
        kpts0 = _rescaled(pair["kpts0"], self.factors[f0])
        kpts1 = _rescaled(pair["kpts1"], self.factors[f1])
        image0, image1 = self.frames[f0], self.frames[f1]
        size = self.size
        anchor = kpts0[rng.integers(len(kpts0))] - rng.uniform(0, size, 2)  # crop holds tracks
        x0 = int(np.clip(round(anchor[0]), 0, image0.shape[1] - size))
        y0 = int(np.clip(round(anchor[1]), 0, image0.shape[0] - size))
        in0 = (kpts0[:, 0] >= x0) & (kpts0[:, 0] < x0 + size)
        in0 &= (kpts0[:, 1] >= y0) & (kpts0[:, 1] < y0 + size)
        shift = np.median(kpts1[in0] - kpts0[in0], 0) if in0.any() else np.zeros(2)
        x1 = int(np.clip(round(x0 + shift[0]), 0, image1.shape[1] - size))
        y1 = int(np.clip(round(y0 + shift[1]), 0, image1.shape[0] - size))
        local0 = kpts0 - (x0, y0)
        local1 = kpts1 - (x1, y1)
        keep = ((local0 >= -0.5) & (local0 < size - 0.5)).all(1)
        keep &= ((local1 >= -0.5) & (local1 < size - 0.5)).all(1)
        local0, local1 = local0[keep], local1[keep]
        return TrainPair(
            np.ascontiguousarray(image0[y0 : y0 + size, x0 : x0 + size]),
            np.ascontiguousarray(image1[y1 : y1 + size, x1 : x1 + size]),
            points_flow(local0, local1, (size, size)),
            points_flow(local1, local0, (size, size)),
            "video",
        )


def _rescaled(points: np.ndarray, factor: float) -> np.ndarray:
    """Pixel coordinates of an image resized by ``factor`` (pixel-centre convention)."""
    return (points.astype(np.float64) + 0.5) * factor - 0.5
