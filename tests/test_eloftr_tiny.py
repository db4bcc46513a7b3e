"""The shipped default-candidate model: its files in assets/, that it loads strictly with
its stored architecture, and that it registers a real image under a known warp."""

from __future__ import annotations

import json

import numpy as np

from matchers.geometry import EstimatorOptions, warp_image
from matchers.imageio import load_image
from matchers.metrics import corner_error
from matchers.registry import REGISTRY, TINY_ELOFTR, create_matcher

ASSET = TINY_ELOFTR.parent


def test_shipped_files_are_small_and_complete():
    assert TINY_ELOFTR.stat().st_size < 8 * 2**20  # a few MB
    for name in ("train_config.json", "data_manifest.json", "train_log.jsonl", "README.md"):
        assert (ASSET / name).is_file(), name
    config = json.loads((ASSET / "train_config.json").read_text())
    log = (ASSET / "train_log.jsonl").read_text().splitlines()
    assert json.loads(log[-1])["step"] == config["optim"]["steps"]


def test_shipped_weights_load_and_register_a_warped_image():
    assert REGISTRY["eloftr-tiny"].missing_weights() is None
    matcher = create_matcher("eloftr-tiny")
    assert sum(p.numel() for p in matcher.model.parameters()) < 2_000_000
    image0 = load_image(ASSET.parent / "examples" / "histology_reference.jpg").rgb
    height, width = image0.shape[:2]
    angle = np.radians(12.0)
    H = np.array(
        [
            [0.9 * np.cos(angle), -0.9 * np.sin(angle), 0.08 * width],
            [0.9 * np.sin(angle), 0.9 * np.cos(angle), -0.03 * height],
            [0.0, 0.0, 1.0],
        ]
    )
    image1 = warp_image(image0, H, (width, height))
    matches = matcher.match(image0, image1)
    assert len(matches) >= 50
    fit = EstimatorOptions(model="affine").fit(matches.kpts0, matches.kpts1, matches.confidence)
    assert fit.success and corner_error(fit.matrix, H, width, height) < 5.0
