"""Classical sparse matchers: SIFT (optionally RootSIFT), ORB and AKAZE with OpenCV.

Keypoints are detected on the grey image, the strongest ``max_keypoints`` by
detector response are described, and descriptors are matched by nearest
neighbour with Lowe's ratio test and/or a mutual check. A match's confidence is
1 - d1 / d2, one minus the ratio of its nearest to its second-nearest distance.
"""

from __future__ import annotations

from abc import abstractmethod
from typing import ClassVar

import cv2
import numpy as np

from .base import COMMON_CONF, Matcher
from .prepare import resize_longest_edge, to_grey
from .types import Matches

CLASSICAL_CONF = {
    **COMMON_CONF,
    "max_keypoints": 8000,  # strongest detections described per image (None: all)
    "ratio": 0.8,  # Lowe's ratio test threshold on d1 / d2 (None: off)
    "mutual": True,  # keep mutual nearest neighbours only
}


class _OpenCVMatcher(Matcher):
    norm: ClassVar[int] = cv2.NORM_L2
    DEFAULT_CONF = CLASSICAL_CONF

    @abstractmethod
    def _detector(self):
        """A fresh OpenCV Feature2D (detectors are not thread-safe, so one per call)."""

    def describe(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """(K, 2) keypoint positions and (K, D) descriptors (None when K = 0)."""
        grey = to_grey(image)
        detector = self._detector()
        keypoints = sorted(detector.detect(grey, None), key=lambda k: -k.response)
        keypoints = keypoints[: self.conf["max_keypoints"]]
        if not keypoints:
            return np.zeros((0, 2), np.float32), None
        keypoints, descriptors = detector.compute(grey, keypoints)
        if descriptors is None or not len(keypoints):
            return np.zeros((0, 2), np.float32), None
        return np.array([k.pt for k in keypoints], np.float32), self._postprocess(descriptors)

    def _postprocess(self, descriptors: np.ndarray) -> np.ndarray:
        return descriptors

    def _features(self, image: np.ndarray):
        """Keypoints in original pixels and descriptors of one image."""
        resized = resize_longest_edge(image, self.conf["resize_max"])
        points, descriptors = self.describe(resized.image)
        return resized.to_original(points), descriptors

    def _match_features(self, features0, features1) -> Matches:
        (points0, descriptors0), (points1, descriptors1) = features0, features1
        if descriptors0 is None or descriptors1 is None:
            return Matches.empty()
        index0, index1, confidence = match_descriptors(
            descriptors0, descriptors1, self.norm, self.conf["ratio"], self.conf["mutual"]
        )
        return Matches(points0[index0], points1[index1], confidence)

    def _match(self, image0: np.ndarray, image1: np.ndarray) -> Matches:
        return self._match_features(self._features(image0), self._features(image1))

    def match_pairs(self, images, pairs, progress=None):
        """Each image is described once, however many pairs it is in."""
        features = {
            i: self._features(images[i]) for i in sorted({i for pair in pairs for i in pair})
        }
        found = {}
        for done, (i, j) in enumerate(pairs):
            matches = self._match_features(features[i], features[j])
            found[(i, j)] = matches.above(self.conf["match_threshold"]).strongest(
                self.conf["max_matches"]
            )
            if progress:
                progress((done + 1) / len(pairs), f"matched images {i} and {j}")
        return found


def match_descriptors(
    descriptors0: np.ndarray, descriptors1: np.ndarray, norm: int, ratio: float | None, mutual: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest-neighbour matching with ratio test and/or mutual check.

    Returns:
        index0 (M,), index1 (M,) and confidence (M,) = 1 - d1 / d2 (1 when image 1
        has a single descriptor).
    """
    if norm == cv2.NORM_L2:
        index1, nearest, second, best0_of1 = _l2_neighbours(descriptors0, descriptors1)
    else:
        index1, nearest, second, best0_of1 = _hamming_neighbours(
            descriptors0, descriptors1, norm, mutual
        )
    index0 = np.arange(len(descriptors0))
    with np.errstate(divide="ignore", invalid="ignore"):
        distance_ratio = np.where(second > 0, nearest / second, 1.0)
    keep = np.ones(len(index0), bool)
    if ratio is not None:
        keep &= distance_ratio < ratio
    if mutual:
        keep &= best0_of1[index1] == index0
    confidence = np.clip(1.0 - distance_ratio, 0.0, 1.0)
    return index0[keep], index1[keep], confidence[keep].astype(np.float32)


def _l2_neighbours(descriptors0: np.ndarray, descriptors1: np.ndarray, chunk: int = 2048):
    """Exhaustive L2 nearest and second-nearest neighbours by matrix products (torch,
    in row chunks to bound memory), and each image-1 descriptor's nearest in image 0."""
    import torch

    d0 = torch.from_numpy(np.ascontiguousarray(descriptors0, np.float32))
    d1 = torch.from_numpy(np.ascontiguousarray(descriptors1, np.float32))
    squared1 = (d1 * d1).sum(dim=1)
    index1, nearest, second = [], [], []
    column_best = torch.full((len(d1),), float("inf"))
    column_arg = torch.zeros(len(d1), dtype=torch.int64)
    with torch.inference_mode():
        for start in range(0, len(d0), chunk):
            rows = d0[start : start + chunk]
            distance2 = (
                (rows * rows).sum(dim=1, keepdim=True) + squared1 - 2 * rows @ d1.T
            ).clamp_min_(0)
            values, indices = distance2.topk(min(2, len(d1)), dim=1, largest=False)
            index1.append(indices[:, 0])
            nearest.append(values[:, 0])
            second.append(
                values[:, 1] if values.shape[1] > 1 else torch.full((len(rows),), float("inf"))
            )
            best, arg = distance2.min(dim=0)
            better = best < column_best
            column_best[better], column_arg[better] = best[better], arg[better] + start
    return (
        torch.cat(index1).numpy(),
        torch.cat(nearest).sqrt().double().numpy(),
        torch.cat(second).sqrt().double().numpy(),
        column_arg.numpy(),
    )


def _hamming_neighbours(descriptors0, descriptors1, norm: int, mutual: bool):
    """The same for binary descriptors, with OpenCV's brute-force matcher."""
    matcher = cv2.BFMatcher(norm)
    forward = matcher.knnMatch(descriptors0, descriptors1, k=2)
    index1 = np.array([pair[0].trainIdx for pair in forward], np.int64)
    nearest = np.array([pair[0].distance for pair in forward], np.float64)
    second = np.array([pair[1].distance if len(pair) > 1 else np.inf for pair in forward])
    best0_of1 = np.full(len(descriptors1), -1, np.int64)
    if mutual:
        backward = matcher.match(descriptors1, descriptors0)
        best0_of1[[m.queryIdx for m in backward]] = [m.trainIdx for m in backward]
    return index1, nearest, second, best0_of1


class SiftMatcher(_OpenCVMatcher):
    """SIFT (Lowe 2004); ``root_sift`` applies Hellinger normalisation (Arandjelovic 2012)."""

    DEFAULT_CONF = {**CLASSICAL_CONF, "root_sift": False}  # root_sift: L1-normalise, then sqrt

    def _detector(self):
        return cv2.SIFT_create()

    def _postprocess(self, descriptors: np.ndarray) -> np.ndarray:
        if not self.conf["root_sift"]:
            return descriptors
        l1 = np.abs(descriptors).sum(axis=1, keepdims=True)
        return np.sqrt(descriptors / np.maximum(l1, 1e-12)).astype(np.float32)


class OrbMatcher(_OpenCVMatcher):
    """ORB (Rublee 2011): FAST corners with rotated BRIEF, Hamming distance."""

    norm = cv2.NORM_HAMMING

    def _detector(self):
        return cv2.ORB_create(nfeatures=self.conf["max_keypoints"] or 100_000)


class AkazeMatcher(_OpenCVMatcher):
    """AKAZE (Alcantarilla 2013): nonlinear scale space, binary M-LDB, Hamming distance."""

    norm = cv2.NORM_HAMMING

    def _detector(self):
        return cv2.AKAZE_create()
