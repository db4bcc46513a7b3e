"""Learning-free global alignment: ours (matchers/global_align.py) vs SimpleITK mutual information.

Both register image 0 (moving) to image 1 (fixed) with a similarity transform, on the same
corner-protocol pairs (SRIF, Harvard, Oxford layouts under the given folders). Printed per
dataset: SR@5/10/20 (% of pairs whose mean corner error is under 5/10/20 px, the paper's
error, see matchers/metrics.py) and the median seconds per pair (image loading excluded).

The SimpleITK anchor is the product owner's specification: Mattes mutual information (32 bins,
20 % random sampling), a Similarity2DTransform, regular-step gradient descent, shrink factors
4/2/1 with smoothing sigmas 2/1/0, 13 starting rotations over +-90 degrees, the starting scale
from the area ratio, keep the best final metric. SimpleITK is NOT a project dependency; this
benchmark alone needs it (``pip install SimpleITK``).

    python bench/global_align.py ../shared/data/validation/srif [--pairs 1-20]
        [--method ours --method sitk] [--threads 2] [--verbose]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

SITK_STARTS_DEG = np.linspace(-90.0, 90.0, 13)  # the anchor's starting rotations
SITK_ITERATIONS = 100  # gradient-descent iterations per pyramid level
SITK_SEED = 1  # metric sampling seed, for repeatable figures


def sitk_align(grey0: np.ndarray, grey1: np.ndarray, threads: int) -> tuple[np.ndarray, float]:
    """(3x3 similarity image 0 -> image 1, best Mattes MI) by SimpleITK: the anchor (see the
    module docstring).

    Args:
        grey0, grey1: (H0, W0), (H1, W1) float32 images in [0, 1].
    """
    try:
        import SimpleITK as sitk
    except ImportError as error:  # pragma: no cover - depends on the machine
        raise SystemExit(
            "the SimpleITK anchor needs SimpleITK, which is not a project dependency: "
            "pip install SimpleITK (or run with --method ours)"
        ) from error
    sitk.ProcessObject.SetGlobalDefaultNumberOfThreads(threads)
    fixed = sitk.GetImageFromArray(grey1.astype(np.float32))
    moving = sitk.GetImageFromArray(grey0.astype(np.float32))
    # ITK transforms map fixed (image-1) points to moving (image-0) points; pixel centres
    # sit at integer physical coordinates (spacing 1, origin 0), as in OpenCV.
    centre1 = np.array([grey1.shape[1] - 1, grey1.shape[0] - 1]) / 2
    centre0 = np.array([grey0.shape[1] - 1, grey0.shape[0] - 1]) / 2
    scale = np.sqrt(grey0.size / grey1.size)
    best = None
    for start in SITK_STARTS_DEG:
        transform = sitk.Similarity2DTransform(
            float(scale), float(np.radians(start)), tuple(centre0 - centre1), tuple(centre1)
        )
        method = sitk.ImageRegistrationMethod()
        method.SetMetricAsMattesMutualInformation(numberOfHistogramBins=32)
        method.SetMetricSamplingStrategy(method.RANDOM)
        method.SetMetricSamplingPercentage(0.2, SITK_SEED)
        method.SetInterpolator(sitk.sitkLinear)
        method.SetOptimizerAsRegularStepGradientDescent(
            learningRate=1.0, minStep=1e-4, numberOfIterations=SITK_ITERATIONS
        )
        method.SetOptimizerScalesFromPhysicalShift()
        method.SetShrinkFactorsPerLevel([4, 2, 1])
        method.SetSmoothingSigmasPerLevel([2, 1, 0])
        method.SetInitialTransform(transform, inPlace=True)
        try:
            method.Execute(fixed, moving)
        except RuntimeError:  # e.g. all samples mapped outside the moving image
            continue
        metric = method.GetMetricValue()  # Mattes MI is negated: lower is better
        if best is None or metric < best[0]:
            best = (metric, sitk.Similarity2DTransform(transform))
    if best is None:
        return np.eye(3), float("nan")
    fitted = best[1]
    T = np.eye(3)  # fixed -> moving: x0 = A (x1 - c) + c + t
    A = np.array(fitted.GetMatrix()).reshape(2, 2)
    c, t = np.array(fitted.GetCenter()), np.array(fitted.GetTranslation())
    T[:2, :2], T[:2, 2] = A, c + t - A @ c
    return np.linalg.inv(T), float(best[0])


def ours_align(grey0: np.ndarray, grey1: np.ndarray) -> tuple[np.ndarray, float]:
    """(3x3 similarity image 0 -> image 1, its score) by matchers/global_align.py."""
    from matchers.global_align import global_alignment

    best = global_alignment(grey0, grey1, k=1)[0]
    return best.matrix, best.score


def grey(image) -> np.ndarray:
    """A loaded image (its (H, W, 3) uint8 ``rgb``) -> (H, W) float32 in [0, 1]."""
    return cv2.cvtColor(image.rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+")
    parser.add_argument("--pairs", help="1-based positions within each dataset, e.g. 1-10")
    parser.add_argument("--method", action="append", choices=["ours", "sitk"])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--verbose", action="store_true", help="one line per pair")
    args = parser.parse_args()

    from evaluation.datasets import discover, parse_positions
    from evaluation.runner import load_pair_images
    from matchers.metrics import THRESHOLDS, corner_error

    cv2.setNumThreads(args.threads)
    methods = {
        "ours": ours_align,
        "sitk": lambda g0, g1: sitk_align(g0, g1, args.threads),
    }
    chosen = args.method or ["ours", "sitk"]
    header = "".join(f" SR@{t:<3d}" for t in THRESHOLDS)
    rows = []
    for folder in args.folders:
        for dataset in discover(folder):
            if dataset.protocol != "corners":
                continue
            dataset = dataset.select(parse_positions(args.pairs))
            errors = {name: [] for name in chosen}
            seconds = {name: [] for name in chosen}
            for pair in dataset.pairs:
                image0, image1 = load_pair_images(pair)
                grey0, grey1 = grey(image0), grey(image1)
                for name in chosen:
                    start = time.perf_counter()
                    H, score = methods[name](grey0, grey1)
                    seconds[name].append(time.perf_counter() - start)
                    error = corner_error(H, pair.H_0to1, grey0.shape[1], grey0.shape[0])
                    errors[name].append(error)
                    if args.verbose:
                        print(
                            f"  {dataset.name} {pair.name} {name}: {error:8.1f} px, "
                            f"score {score:.3f}",
                            flush=True,
                        )
            for name in chosen:
                found = np.array(errors[name])
                rates = "".join(f" {100 * np.mean(found < t):6.0f}" for t in THRESHOLDS)
                rows.append(
                    f"{dataset.name:24s} {name:5s} {len(found):3d}{rates} "
                    f"{np.median(seconds[name]):8.3f}"
                )
                print(rows[-1], flush=True)
    print(f"\n{'dataset':24s} {'method':5s} {'n':>3s}{header} {'median s':>8s}")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
