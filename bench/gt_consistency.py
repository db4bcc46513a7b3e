"""Check a corner-protocol dataset's ground truth against two independent registrations.

Per pair, image 0 is registered to image 1 by methods that share no code:
(a) each matcher through the evaluation's pipeline (what ``matchanything eval`` scores: the
default global pre-alignment, the matcher, the RANSAC fit; ``--prealign none`` matches the pair
as given, keeping (a) free of any orientation search), and
(b) an exhaustive search over similarity transforms (rotation and scale on a grid, then a
finer one; translation by FFT cross-correlation) of the polarity-blind gradient-orientation
field (the doubled angle of the gradient, weighted by the square root of its magnitude),
which is learned from nothing (the idea of FFT-based normalised-gradient-field alignment,
"Cross-Sim-NGF", arXiv 2110.10156). Both are compared with the ground truth and with each other
(mean corner distance, the evaluation's error). Where the search recovers the ground truth
on the other categories, agrees with the matchers and not with the ground truth, the ground
truth does not describe the images (SRIF Optical-SAR: see docs/evaluation.md).

    python bench/gt_consistency.py ../shared/data/multimodal/srif/Optical-SAR
        ../shared/data/multimodal/srif/Optical-Optical [--pairs 1-10]
        [--matcher eloftr-tiny --matcher sift ...] [--prealign global|none]
"""

from __future__ import annotations

import argparse

import cv2
import numpy as np

AGREE_PX = 10.0  # corner distance under which two estimates count as the same
SEARCH_SIDE = 256  # the search runs with image 1 resized to this longest side
ANGLES = np.arange(-180.0, 180.0, 3.0)
SCALES = np.exp(np.linspace(np.log(0.4), np.log(2.5), 17))


def orientation_field(grey: np.ndarray) -> np.ndarray:
    """Complex doubled-angle gradient field, smoothed, weighted by sqrt(magnitude)."""
    smooth = cv2.GaussianBlur(grey, (0, 0), 2.0)
    gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1)
    doubled = (gx + 1j * gy) ** 2
    doubled = cv2.GaussianBlur(doubled.real, (0, 0), 2.0) + 1j * cv2.GaussianBlur(
        doubled.imag, (0, 0), 2.0
    )
    return doubled / (np.sqrt(np.abs(doubled)) + 1e-3)


class OrientationSearch:
    """Best similarity from grey image 0 to grey image 1 by orientation correlation."""

    def __init__(self, grey1: np.ndarray):
        self.shape = grey1.shape
        self.side = 2 * max(grey1.shape)
        self.spectrum1 = np.fft.fft2(self._pad(orientation_field(grey1)))

    def _pad(self, field: np.ndarray) -> np.ndarray:
        padded = np.zeros((self.side, self.side), np.complex128)
        padded[: field.shape[0], : field.shape[1]] = field
        return padded

    def score(self, grey0: np.ndarray, angle: float, scale: float) -> tuple[float, np.ndarray]:
        """Correlation peak and the 2x3 transform for this rotation and scale."""
        h, w = self.shape
        centre0 = (grey0.shape[1] / 2, grey0.shape[0] / 2)
        M = cv2.getRotationMatrix2D(centre0, angle, scale)
        M[:, 2] += [w / 2 - centre0[0], h / 2 - centre0[1]]
        warped = cv2.warpAffine(grey0, M, (w, h))
        inside = cv2.warpAffine(np.ones_like(grey0), M, (w, h)) > 0.99
        spectrum0 = np.fft.fft2(self._pad(orientation_field(warped) * inside))
        correlation = np.fft.ifft2(self.spectrum1 * np.conj(spectrum0)).real
        peak = int(np.argmax(correlation))
        dy, dx = np.unravel_index(peak, correlation.shape)
        dy = dy - self.side if dy > self.side // 2 else dy
        dx = dx - self.side if dx > self.side // 2 else dx
        M[:, 2] += [dx, dy]
        return float(correlation.flat[peak]), M

    def best(self, grey0: np.ndarray) -> np.ndarray:
        """Coarse grid over ANGLES x SCALES, then a finer grid around the winner."""
        _, angle, scale = max((self.score(grey0, a, s)[0], a, s) for a in ANGLES for s in SCALES)
        fine = (
            self.score(grey0, a, s)
            for a in angle + np.arange(-3.0, 3.01, 0.5)
            for s in scale * np.exp(np.linspace(-0.06, 0.06, 13))
        )
        return max(fine, key=lambda found: found[0])[1]


def search_transform(image0: np.ndarray, image1: np.ndarray) -> np.ndarray:
    """3x3 similarity image 0 -> image 1 (full-resolution pixels) from the search."""
    k = SEARCH_SIDE / max(image1.shape[:2])
    grey0 = cv2.cvtColor(image0, cv2.COLOR_RGB2GRAY).astype(np.float32)
    grey1 = cv2.cvtColor(image1, cv2.COLOR_RGB2GRAY).astype(np.float32)
    grey0 = cv2.resize(grey0, None, fx=k, fy=k, interpolation=cv2.INTER_AREA)
    grey1 = cv2.resize(grey1, None, fx=k, fy=k, interpolation=cv2.INTER_AREA)
    small = np.vstack([OrientationSearch(grey1).best(grey0), [0, 0, 1]])
    down = np.diag([k, k, 1.0])
    return np.linalg.inv(down) @ small @ down


def describe(H: np.ndarray | None) -> str:
    if H is None:
        return "no fit"
    angle = np.degrees(np.arctan2(H[1, 0], H[0, 0]))
    return f"{angle:+5.0f} deg x{np.sqrt(abs(np.linalg.det(H[:2, :2]))):.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+")
    parser.add_argument("--pairs", default="1-10")
    parser.add_argument("--matcher", action="append", help="repeatable (default: eloftr-tiny)")
    parser.add_argument(
        "--prealign", choices=("global", "none"), default="global", help="as matchanything eval"
    )
    args = parser.parse_args()

    from evaluation.datasets import discover, parse_positions
    from evaluation.runner import dataset_settings, load_pair_images
    from matchers.metrics import corner_error
    from matchers.pipeline import match_pair
    from matchers.registry import create_matcher
    from matchers.settings import MatchSettings

    matchers = {name: create_matcher(name) for name in args.matcher or ["eloftr-tiny"]}
    for folder in args.folders:
        for dataset in discover(folder):
            if dataset.protocol != "corners":
                continue
            dataset = dataset.select(parse_positions(args.pairs))
            settings = {
                name: dataset_settings(MatchSettings(name, prealign=args.prealign), dataset)
                for name in matchers
            }
            print(f"\n{dataset.name} (corner distances in px)")
            search_right = 0
            right = dict.fromkeys(matchers, 0)  # within AGREE_PX of the ground truth
            agree = dict.fromkeys(matchers, 0)  # within AGREE_PX of the search
            for pair in dataset.pairs:
                loaded = load_pair_images(pair)
                image0, image1 = (image.rgb for image in loaded)
                w0, h0 = image0.shape[1], image0.shape[0]
                found = search_transform(image0, image1)
                search_vs_gt = corner_error(found, pair.H_0to1, w0, h0)
                search_right += search_vs_gt < AGREE_PX
                print(
                    f"  {pair.name} ({w0}x{h0}): ground truth {describe(pair.H_0to1)}, "
                    f"search {describe(found)}, search-gt {search_vs_gt:.1f}",
                    flush=True,
                )
                for name, matcher in matchers.items():
                    fit = match_pair(*loaded, matcher, settings[name]).geometry
                    vs_gt = corner_error(fit.matrix, pair.H_0to1, w0, h0)
                    vs_search = corner_error(fit.matrix, found, w0, h0)
                    right[name] += vs_gt < AGREE_PX
                    agree[name] += vs_search < AGREE_PX
                    print(
                        f"    {name}: {describe(fit.matrix)} ({fit.num_inliers} inliers), "
                        f"{name}-gt {vs_gt:.1f}, {name}-search {vs_search:.1f}",
                        flush=True,
                    )
            n = len(dataset.pairs)
            print(f"  within {AGREE_PX:.0f} px of the ground truth: search {search_right}/{n}")
            for name in matchers:
                print(
                    f"  {name}: within {AGREE_PX:.0f} px of the ground truth {right[name]}/{n}, "
                    f"of the search {agree[name]}/{n}"
                )


if __name__ == "__main__":
    main()
