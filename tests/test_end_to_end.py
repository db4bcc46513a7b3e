"""Tier 3: real pairs with known ground truth, thresholds on accuracy."""

import cv2
import numpy as np
import pytest

from evaluation.datasets import discover
from evaluation.runner import dataset_settings, evaluate, load_pair_images, summarize
from matchers import create_matcher, load_image
from matchers.geometry import EstimatorOptions
from matchers.metrics import corner_error, exact_auc, success_rates
from matchers.prepare import to_grey
from matchers.settings import MatchSettings

pytestmark = pytest.mark.data


SIFT = create_matcher("sift")


def test_sift_recovers_graf1_to_graf3(data_dir):
    folder = data_dir / "homography/graf"
    image0, image1 = load_image(folder / "graf1.png"), load_image(folder / "graf3.png")
    storage = cv2.FileStorage(str(folder / "H1to3p.xml"), cv2.FILE_STORAGE_READ)
    H_gt = storage.getNode("H13").mat()
    matches = create_matcher("sift").match(image0.rgb, image1.rgb)
    fit = EstimatorOptions("homography", "ransac", threshold=2.0).fit(matches.kpts0, matches.kpts1)
    error = corner_error(fit.matrix, H_gt, image0.width, image0.height)
    print(
        f"graf1->graf3: {len(matches)} matches, {fit.num_inliers} inliers, "
        f"corner error {error:.2f} px"
    )
    assert error < 3.0


def plain_opencv_sift_errors(dataset):
    """The issue's baseline: 8k SIFT, ratio 0.8, affine RANSAC 3 px, nothing else."""
    errors = []
    for pair in dataset.pairs:
        image0, image1 = (to_grey(im.rgb) for im in load_pair_images(pair))
        sift = cv2.SIFT_create(8000)
        k0, d0 = sift.detectAndCompute(image0, None)
        k1, d1 = sift.detectAndCompute(image1, None)
        good = [
            m for m, n in cv2.BFMatcher().knnMatch(d0, d1, k=2) if m.distance < 0.8 * n.distance
        ]
        A = None
        if len(good) >= 3:
            A, _ = cv2.estimateAffine2D(
                np.float32([k0[m.queryIdx].pt for m in good]),
                np.float32([k1[m.trainIdx].pt for m in good]),
                method=cv2.RANSAC,
                ransacReprojThreshold=3.0,
                confidence=0.99999,
            )
        H = None if A is None else np.vstack([A, [0, 0, 1]])
        errors.append(corner_error(H, pair.H_0to1, image0.shape[1], image0.shape[0]))
    return errors


def test_sift_on_srif_optical_optical_matches_the_plain_baseline(data_dir):
    dataset = discover(data_dir / "multimodal/srif/Optical-Optical")[0].select(list(range(1, 11)))
    baseline = plain_opencv_sift_errors(dataset)
    (ours,) = summarize(
        evaluate(create_matcher("sift"), dataset_settings("sift", dataset), dataset)
    )
    base_sr, base_auc = success_rates(baseline), exact_auc(baseline)
    print(f"ours SR {ours.success} AUC {ours.auc}; baseline SR {base_sr} AUC {base_auc}")
    assert ours.success[20] >= base_sr[20] and ours.success[20] >= 0.6
    assert ours.auc[20] >= base_auc[20]


def test_sift_fails_on_optical_map_as_in_the_paper(data_dir):
    dataset = discover(data_dir / "multimodal/srif/Optical-Map")[0].select(list(range(1, 11)))
    plain = dataset_settings(MatchSettings("sift", prealign="none"), dataset)
    (summary,) = summarize(evaluate(create_matcher("sift"), plain, dataset))
    assert summary.success[10] <= 0.1
