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
from .resize import resize_longest_edge
from .types import Matches

CLASSICAL_CONF = {
    **COMMON_CONF,
    "max_keypoints": 8000,  # strongest detections described per image (None: all)
    "ratio": 0.8,  # Lowe's ratio test threshold on d1 / d2 (None: off)
    "mutual": True,  # keep mutual nearest neighbours only
}


def to_grey(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 grey from (H, W) grey or (H, W, 3) RGB uint8."""
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)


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

    def _match(self, image0: np.ndarray, image1: np.ndarray) -> Matches:
        resized0 = resize_longest_edge(image0, self.conf["resize_max"])
        resized1 = resize_longest_edge(image1, self.conf["resize_max"])
        points0, descriptors0 = self.describe(resized0.image)
        points1, descriptors1 = self.describe(resized1.image)
        if descriptors0 is None or descriptors1 is None:
            return Matches.empty()
        index0, index1, confidence = match_descriptors(
            descriptors0, descriptors1, self.norm, self.conf["ratio"], self.conf["mutual"]
        )
        return Matches(
            resized0.to_original(points0[index0]), resized1.to_original(points1[index1]), confidence
        )


def match_descriptors(
    descriptors0: np.ndarray, descriptors1: np.ndarray, norm: int, ratio: float | None, mutual: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest-neighbour matching with ratio test and/or mutual check.

    Returns:
        index0 (M,), index1 (M,) and confidence (M,) = 1 - d1 / d2 (1 when image 1
        has a single descriptor).
    """
    matcher = cv2.BFMatcher(norm)
    forward = matcher.knnMatch(descriptors0, descriptors1, k=2)
    index0 = np.array([pair[0].queryIdx for pair in forward], np.int64)
    index1 = np.array([pair[0].trainIdx for pair in forward], np.int64)
    nearest = np.array([pair[0].distance for pair in forward], np.float64)
    second = np.array([pair[1].distance if len(pair) > 1 else np.inf for pair in forward])
    with np.errstate(divide="ignore", invalid="ignore"):
        distance_ratio = np.where(second > 0, nearest / second, 1.0)
    keep = np.ones(len(index0), bool)
    if ratio is not None:
        keep &= distance_ratio < ratio
    if mutual:
        backward = matcher.match(descriptors1, descriptors0)
        best0_of1 = np.full(len(descriptors1), -1, np.int64)
        best0_of1[[m.queryIdx for m in backward]] = [m.trainIdx for m in backward]
        keep &= best0_of1[index1] == index0
    confidence = np.clip(1.0 - distance_ratio, 0.0, 1.0)
    return index0[keep], index1[keep], confidence[keep].astype(np.float32)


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
