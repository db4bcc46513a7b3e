"""The cross-modal appearance statistics on constructed pairs, the fitted thermal stimulus,
its training config, and the fit itself on real visible/thermal pairs."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import textured_image

from pretrain.config import load_config
from pretrain.paired import scene_of
from pretrain.stimulus import (
    THERMAL_BOUNDS,
    THERMAL_FITTED,
    fitted_thermal_ranges,
    resolve,
    thermal,
)
from pretrain.stimulus_fit import real_crops, stimulus_statistics
from pretrain.stimulus_stats import (
    STATISTICS,
    aligned_crops,
    distance,
    pair_statistics,
    summarise,
)

ROOT = Path(__file__).resolve().parents[1]


def smooth_noise(seed: int, size: int = 384) -> np.ndarray:
    noise = np.random.default_rng(seed).normal(0, 1, (size, size)).astype(np.float32)
    noise = cv2.GaussianBlur(noise, (0, 0), 1.0)
    return np.clip(128 + noise / noise.std() * 40, 0, 255).astype(np.uint8)


def test_statistics_of_identical_inverted_and_unrelated_images():
    image = textured_image(224, 288, seed=3)
    same = pair_statistics(image, image)
    assert same == pytest.approx(
        {"orientation": 1, "polarity": 1, "inversion": 0, "magnitude": 1}, abs=1e-5
    )
    negated = pair_statistics(image, 255 - image)
    assert negated == pytest.approx(
        {"orientation": 1, "polarity": -1, "inversion": 1, "magnitude": 1}, abs=1e-5
    )
    # a monotonic remap keeps the orientation and the polarity, only weights change
    gamma = (255 * (image / 255.0) ** 2.5).astype(np.uint8)
    remapped = pair_statistics(image, gamma)
    assert remapped["orientation"] > 0.9 and remapped["polarity"] > 0.9
    assert remapped["inversion"] < 0.05
    # independent noise: chance values (0.5 for the inversion rate, 0 for the rest; their
    # sds over seeds are 0.013, 0.023, 0.019 and 0.006)
    unrelated = pair_statistics(smooth_noise(1), smooth_noise(2))
    assert abs(unrelated["orientation"]) < 0.1 and abs(unrelated["polarity"]) < 0.1
    assert abs(unrelated["magnitude"]) < 0.05 and abs(unrelated["inversion"] - 0.5) < 0.1
    # a constant image has no edges and no texture to compare
    flat = pair_statistics(image, np.full_like(image, 90))
    assert all(np.isnan(flat[name]) for name in STATISTICS)
    with pytest.raises(ValueError, match="sizes"):
        pair_statistics(image, image[:100])


def test_statistics_ignore_geometry_applied_to_both():
    image = textured_image(224, 224, seed=4)
    other = thermal(image, None, np.random.default_rng(0))
    reference = pair_statistics(image, other)
    for turn in (np.rot90, np.fliplr, np.flipud):
        moved = pair_statistics(
            np.ascontiguousarray(turn(image)), np.ascontiguousarray(turn(other))
        )
        assert moved == pytest.approx(reference, abs=1e-4), turn.__name__


def test_summary_distance_and_crops():
    rows = [{name: value for name in STATISTICS} for value in (0.2, 0.4, float("nan"))]
    summary = summarise(rows)
    assert summary["polarity"] == pytest.approx((0.3, 0.1))
    assert distance(summary, summary) == 0
    shifted = {name: (mean + 0.1, sd) for name, (mean, sd) in summary.items()}
    assert distance(summary, shifted) == pytest.approx(len(STATISTICS) * 1.0)
    image = textured_image(480, 640, seed=5)
    crops = aligned_crops(image, 255 - image)
    assert len(crops) == 3 and all(a.shape == (224, 224, 3) for a, _ in crops)
    assert all(np.array_equal(b, 255 - a) for a, b in crops)  # the same pixels of both
    resized = cv2.resize(image, (384, 288), interpolation=cv2.INTER_AREA)
    assert np.array_equal(crops[0][0], resized[32:256, :224])
    assert np.array_equal(crops[2][0], resized[32:256, -224:])


def test_fitted_thermal_is_registered_and_stays_within_its_bounds():
    ranges = fitted_thermal_ranges()
    assert set(ranges) == set(THERMAL_BOUNDS)
    for name, (low, high) in ranges.items():
        bound_low, bound_high = THERMAL_BOUNDS[name]
        assert bound_low <= low <= high <= bound_high, name
    record = json.loads(THERMAL_FITTED.read_text())
    assert record["provenance"]["held_scenes"] and record["provenance"]["search"]["evaluations"]
    generator = resolve("thermal_fitted")
    image = textured_image(96, 128, seed=6)
    out = generator(image, None, np.random.default_rng(1))
    assert out.shape == image.shape and out.dtype == np.uint8
    assert np.array_equal(out, generator(image, None, np.random.default_rng(1)))
    assert (out[..., 0] == out[..., 1]).all() and out.std() > 10  # grey, not flat


def test_fitted_config_swaps_only_the_thermal_stimulus():
    configs = ROOT / "configs" / "train"
    paired = load_config(configs / "tiny-paired-orientation.json")
    fitted = load_config(configs / "tiny-paired-orientation-fitted.json")
    weights = dict(paired.stimulus.weights)
    weights["thermal_fitted"] = weights.pop("thermal")
    assert fitted.stimulus.weights == weights
    assert (fitted.model, fitted.data, fitted.optim, fitted.run, fitted.loss) == (
        paired.model,
        paired.data,
        paired.optim,
        paired.run,
        paired.loss,
    )


def _two_pairs_per_scene(folder, entry, split):
    crops, names = real_crops(folder, entry["modalities"], entry["validation"], split)
    scenes = {}
    for k, name in enumerate(names):
        scenes.setdefault(scene_of(Path(name)), []).append(k)
    return [crops[3 * k + j] for ks in scenes.values() for k in (ks[0], ks[-1]) for j in range(3)]


@pytest.mark.data
def test_fitted_thermal_is_closer_to_real_thermal_than_the_hand_made_one(data_dir):
    """The first and last pair of every scene: the fitted stimulus's statistics are under a
    fifth as far from the real visible -> thermal ones as the hand-made stimulus's on the
    fit scenes, under half on the held-apart ones (distances in units of the fit scenes'
    real sds). thermal_ranged with the hand-made ranges gives 0.8 and 0.7."""
    entry = load_config(ROOT / "configs" / "train" / "tiny-paired-orientation.json").data.paired[0]
    folder = data_dir / "train" / entry["path"]
    gaps, unit = {}, None
    for split in ("train", "validation"):
        crops = _two_pairs_per_scene(folder, entry, split)
        real = summarise(pair_statistics(v, o) for v, o in crops)
        unit = unit or real
        for name in ("thermal", "thermal_fitted"):
            rows = stimulus_statistics(resolve(name), [v for v, _ in crops], 7)
            gaps[name, split] = distance(real, summarise(rows), unit)
    assert gaps["thermal_fitted", "train"] < 0.2 * gaps["thermal", "train"], gaps
    assert gaps["thermal_fitted", "validation"] < 0.5 * gaps["thermal", "validation"], gaps
