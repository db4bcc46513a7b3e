"""Classical matchers on synthetic images with a known transform, and the registry."""

import numpy as np
import pytest
from helpers import textured_image

from matchers import REGISTRY, MatcherCache, Matches, create_matcher
from matchers.geometry import EstimatorOptions, warp_image, warp_points
from matchers.metrics import corner_error

H_0to1 = np.array([[0.95, -0.17, 30.0], [0.17, 0.95, 5.0], [0.0, 0.0, 1.0]])  # 10 deg, scale 0.96


@pytest.fixture(scope="module")
def pair():
    image0 = textured_image(300, 400, seed=1)
    return image0, warp_image(image0, H_0to1, (400, 300))


@pytest.mark.parametrize("name", [n for n, info in REGISTRY.items() if not info.needs_weights])
def test_recovers_known_similarity(pair, name):
    matches = create_matcher(name).match(*pair)
    assert isinstance(matches, Matches) and len(matches) >= 30
    assert ((0 <= matches.confidence) & (matches.confidence <= 1)).all()
    residual = np.linalg.norm(warp_points(matches.kpts0, H_0to1) - matches.kpts1, axis=1)
    assert np.mean(residual < 3) > 0.8, f"precision at 3 px {np.mean(residual < 3):.2f}"
    fit = EstimatorOptions("affine").fit(matches.kpts0, matches.kpts1)
    assert corner_error(fit.matrix, H_0to1, 400, 300) < 2.0


@pytest.mark.parametrize("name", ["sift", "orb", "akaze"])
def test_coordinates_are_in_original_pixels_when_resized(pair, name):
    """Matching a 2x upsampled pair at resize 400 must give coordinates of the big images."""
    import cv2

    big0, big1 = (cv2.resize(im, (800, 600), interpolation=cv2.INTER_CUBIC) for im in pair)
    S = np.diag([2.0, 2.0, 1.0])
    T = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1]])  # pixel-centre scaling: x' = 2x + 0.5
    H_big = T @ S @ H_0to1 @ np.linalg.inv(S) @ np.linalg.inv(T)
    matches = create_matcher(name, resize_max=400).match(big0, big1)
    assert matches.kpts0[:, 0].max() > 450  # beyond the resized copy's width
    residual = np.linalg.norm(warp_points(matches.kpts0, H_big) - matches.kpts1, axis=1)
    assert np.median(residual) < 3.0


def test_caps_and_threshold(pair):
    capped = create_matcher("sift", max_matches=10).match(*pair)
    assert len(capped) == 10
    assert (np.diff(capped.confidence) <= 0).all()  # most confident first
    strict = create_matcher("sift", match_threshold=0.6).match(*pair)
    assert len(strict) and strict.confidence.min() >= 0.6
    few = create_matcher("orb", max_keypoints=50).match(*pair)
    assert len(few) <= 50


def test_rootsift_changes_descriptors_not_keypoints(pair):
    plain = create_matcher("sift")
    root = create_matcher("rootsift")
    points_plain, descriptors_plain = plain.describe(pair[0])
    points_root, descriptors_root = root.describe(pair[0])
    np.testing.assert_array_equal(points_plain, points_root)
    np.testing.assert_allclose(np.linalg.norm(descriptors_root, axis=1), 1.0, atol=1e-5)
    assert not np.allclose(descriptors_plain, descriptors_root)


@pytest.mark.parametrize("name", ["sift", "orb", "akaze"])
def test_blank_and_tiny_images_give_zero_matches(name):
    blank = np.zeros((100, 100, 3), np.uint8)
    assert len(create_matcher(name).match(blank, blank)) == 0
    tiny = textured_image(4, 5)
    assert len(create_matcher(name).match(tiny, tiny)) == 0


def test_grey_and_rgb_inputs_agree(pair):
    import cv2

    grey = [cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in pair]
    a = create_matcher("sift").match(*pair)
    b = create_matcher("sift").match(*grey)
    np.testing.assert_allclose(a.kpts0, b.kpts0)


def test_mutual_check_keeps_a_subset(pair):
    loose = create_matcher("sift", mutual=False, ratio=None).match(*pair)
    mutual = create_matcher("sift", mutual=True, ratio=None).match(*pair)
    assert len(mutual) < len(loose)


def test_unknown_names_and_options_are_clear_errors():
    with pytest.raises(ValueError, match="unknown matcher"):
        create_matcher("superglue9000")
    with pytest.raises(ValueError, match="unknown option"):
        create_matcher("sift", ratoi=0.7)


def test_registry_metadata_is_complete():
    for name, info in REGISTRY.items():
        assert info.name == name and info.kind in ("sparse", "semi-dense", "dense")
        conf = info.default_conf()
        assert {"resize_max", "match_threshold", "max_matches"} <= set(conf)
    assert REGISTRY["rootsift"].default_conf()["root_sift"] is True


def test_configured_copies_share_state_and_validate(pair):
    base = create_matcher("sift")
    changed = base.configured(max_matches=5)
    assert base.conf["max_matches"] is None and changed.conf["max_matches"] == 5
    assert len(changed.match(*pair)) == 5
    with pytest.raises(ValueError, match="unknown option"):
        base.configured(colour=True)


def test_cache_builds_once_per_key_and_evicts():
    cache = MatcherCache(capacity=1)
    first = cache.get("sift")
    assert cache.get("sift") is first
    tuned = cache.get("sift", ratio=0.7)  # a run-time option: the same model, configured
    assert tuned is not first and tuned.conf["ratio"] == 0.7 != first.conf["ratio"]
    cache.get("orb")
    assert cache.get("sift") is not first  # evicted as least recently used
    assert cache.loads == 3
