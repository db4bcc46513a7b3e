"""The shipped default model: its files in assets/, that it loads strictly with its stored
architecture, and that it registers a real image under a known warp, also when one side
looks different (contrast inverted, night-like, an edge map, a non-monotonic remap)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from matchers.eloftr import MIN_COARSE_THRESHOLD
from matchers.geometry import EstimatorOptions, warp_image
from matchers.imageio import load_image
from matchers.metrics import corner_error
from matchers.registry import DEFAULT_MATCHER, REGISTRY, TINY_ELOFTR, create_matcher
from pretrain.stimulus import GENERATORS

ASSET = TINY_ELOFTR.parent


def test_shipped_files_are_small_and_complete():
    assert TINY_ELOFTR.stat().st_size < 8 * 2**20  # a few MB
    for name in ("train_config.json", "data_manifest.json", "train_log.jsonl", "README.md"):
        assert (ASSET / name).is_file(), name
    config = json.loads((ASSET / "train_config.json").read_text())
    log = (ASSET / "train_log.jsonl").read_text().splitlines()
    assert json.loads(log[-1])["step"] == config["optim"]["steps"]


def _warped_example():
    image0 = load_image(ASSET.parent / "examples" / "birl_shapes_reference.jpg").rgb
    height, width = image0.shape[:2]
    angle = np.radians(12.0)
    H = np.array(
        [
            [0.9 * np.cos(angle), -0.9 * np.sin(angle), 0.08 * width],
            [0.9 * np.sin(angle), 0.9 * np.cos(angle), -0.03 * height],
            [0.0, 0.0, 1.0],
        ]
    )
    return image0, warp_image(image0, H, (width, height)), H


def _corner_error(matcher, image0, image1, H) -> float:
    matches = matcher.match(image0, image1)
    assert len(matches) >= 50
    fit = EstimatorOptions(model="affine").fit(matches.kpts0, matches.kpts1, matches.confidence)
    assert fit.success, fit.reason
    height, width = image0.shape[:2]
    return corner_error(fit.matrix, H, width, height)


def test_shipped_weights_load_and_register_a_warped_image():
    assert DEFAULT_MATCHER == "eloftr-tiny"
    assert REGISTRY["eloftr-tiny"].missing_weights() is None
    matcher = create_matcher("eloftr-tiny")
    assert sum(p.numel() for p in matcher.model.parameters()) < 2_000_000
    image0, image1, H = _warped_example()
    assert _corner_error(matcher, image0, image1, H) < 5.0


@pytest.mark.parametrize("appearance", ["inverted", "night", "edges", "remap"])
def test_shipped_weights_register_across_an_appearance_change(appearance):
    image0, image1, H = _warped_example()
    if appearance == "inverted":
        image1 = 255 - image1
    else:
        image1 = GENERATORS[appearance](image1, None, np.random.default_rng(3))
    assert _corner_error(create_matcher("eloftr-tiny"), image0, image1, H) < 5.0


def test_high_resolutions_run_without_the_dense_coarse_matrix():
    """At 1280 px (this example is 4:3) the coarse matrix has 19200 x 19200 entries, 1.4 GB
    as float32 and four times that in a dense dual softmax; it is never held, so the pair
    simply runs (the dense implementation refused it)."""
    image0, image1, H = _warped_example()
    matcher = create_matcher("eloftr-tiny", resize_max=1280)
    assert _corner_error(matcher, image0, image1, H) < 5.0


def test_a_zero_threshold_is_floored_so_the_fine_stage_stays_bounded():
    image0, image1, _ = _warped_example()
    matches = [
        create_matcher("eloftr-tiny", resize_max=320, match_threshold=t).match(image0, image1)
        for t in (0.0, MIN_COARSE_THRESHOLD)
    ]
    assert len(matches[0]) == len(matches[1]) > 100
    np.testing.assert_array_equal(matches[0].kpts1, matches[1].kpts1)


def test_bf16_keeps_the_input_layer_and_the_matching_in_float32():
    import torch

    matcher, fast = create_matcher("eloftr-tiny"), create_matcher("eloftr-tiny", bf16=True)
    image = torch.rand(1, 1, 64, 64)
    with torch.autocast("cpu", torch.bfloat16):
        assert matcher.model.backbone.input(image).dtype == torch.float32
    image0, image1, H = _warped_example()
    exact, rounded = matcher.match(image0, image1), fast.match(image0, image1)
    cells = {tuple(p) for p in np.round(exact.kpts0).astype(int)}
    shared = np.mean([tuple(p) in cells for p in np.round(rounded.kpts0).astype(int)])
    assert shared > 0.9 and rounded.confidence.dtype == np.float32
    assert _corner_error(fast, image0, image1, H) < 5.0
