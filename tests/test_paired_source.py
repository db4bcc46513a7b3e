"""The paired data source: aligned modality folders under the homography source's warps,
its ground truth, both directions, the split by scene, its place in the mixture and the
log, the real irvis_m3svd pairs, and an interrupted run that resumes exactly."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import TINY_MODEL

from pretrain.config import DataConfig, StimulusConfig, load_config
from pretrain.data import PairFactory
from pretrain.homography import HomographyConfig, homography_pair
from pretrain.paired import PairedSource, aligned_files, scene_of, split_pairs
from pretrain.train import train

ROOT = Path(__file__).resolve().parents[1]


def texture(height: int, width: int, seed: int) -> np.ndarray:
    """Smooth random RGB texture (features ~20 px, so resampling it stays accurate)."""
    rng = np.random.default_rng(seed)
    noise = rng.random((height // 20, width // 20, 3)).astype(np.float32)
    image = cv2.resize(noise, (width, height), interpolation=cv2.INTER_CUBIC)
    return ((image - image.min()) / np.ptp(image) * 255).astype(np.uint8)


def thermal_of(visible: np.ndarray) -> np.ndarray:
    """A pixel-aligned "other modality": the inverted red channel, grey."""
    return np.repeat(255 - visible[..., :1], 3, axis=2)


def bilinear(image: np.ndarray, points: np.ndarray) -> np.ndarray:
    maps = points.astype(np.float32).reshape(-1, 1, 2)
    return cv2.remap(image.astype(np.float32), maps[..., 0], maps[..., 1], cv2.INTER_LINEAR)


def write_dataset(folder: Path, scenes=("park", "street", "market"), frames=2) -> None:
    """vi/ and ir/ of 120x100 pairs named <scene>_<frame>.png, plus one unmatched file."""
    for modality in ("vi", "ir"):
        (folder / modality).mkdir(parents=True)
    for k, (scene, frame) in enumerate((s, f) for s in scenes for f in range(frames)):
        visible = texture(100, 120, k)
        name = f"{scene}_{frame:04d}.png"
        cv2.imwrite(str(folder / "vi" / name), visible[..., ::-1])
        cv2.imwrite(str(folder / "ir" / name), thermal_of(visible)[..., 0])
    cv2.imwrite(str(folder / "vi" / "lonely_0000.png"), texture(100, 120, 99))


def test_partner_is_warped_exactly_as_the_single_image_source_warps_its_image():
    visible = texture(300, 400, 0)
    infrared = thermal_of(visible)
    conf = HomographyConfig()
    for seed in range(4):
        single = homography_pair(visible, np.random.default_rng(seed), 96, conf)
        paired = homography_pair(visible, np.random.default_rng(seed), 96, conf, infrared)
        # same draws, same crop, same warp: only image 1's modality differs
        np.testing.assert_array_equal(paired.image0, single.image0)
        np.testing.assert_array_equal(paired.flow0, single.flow0)
        np.testing.assert_array_equal(paired.flow1, single.flow1)
        np.testing.assert_array_equal(paired.valid1, single.valid1)
        points0, points1 = paired.matches(step=3)
        inner = ((points1 > 1) & (points1 < 94)).all(1)
        at0 = paired.image0[points0[inner, 1].astype(int), points0[inner, 0].astype(int), 0]
        at1 = bilinear(paired.image1[..., 0], points1[inner]).ravel()
        error = np.abs(255.0 - at0 - at1).mean()  # image 1 shows the inverted red channel
        assert error < 2.0 and np.abs(255.0 - at0 - np.roll(at1, 7)).mean() > 5 * error
    with pytest.raises(ValueError, match="partner"):
        homography_pair(visible, np.random.default_rng(0), 96, conf, infrared[:-1])


def test_aligned_files_and_the_split_by_scene(tmp_path):
    write_dataset(tmp_path)
    pairs, unmatched = aligned_files(tmp_path, ["vi", "ir"])
    assert len(pairs) == 6 and unmatched == ["lonely_0000.png"]
    assert all(a.parent.name == "vi" and b.parent.name == "ir" for a, b in pairs)
    assert all(a.name == b.name for a, b in pairs)
    assert scene_of(Path("0111_1716_0004.png")) == "0111_1716" and scene_of(Path("x.png")) == "x"
    held = split_pairs(pairs, ["street"], "validation")
    kept = split_pairs(pairs, ["street"], "train")
    assert {scene_of(a) for a, _ in held} == {"street"} and len(held) == 2
    assert {scene_of(a) for a, _ in kept} == {"park", "market"} and len(kept) == 4
    with pytest.raises(ValueError, match="not among"):
        split_pairs(pairs, ["stret"], "train")
    with pytest.raises(ValueError, match="split"):
        split_pairs(pairs, [], "test")
    with pytest.raises(FileNotFoundError, match="thermal"):
        aligned_files(tmp_path, ["vi", "thermal"])


def test_paired_source_draws_both_directions_with_exact_ground_truth(tmp_path):
    write_dataset(tmp_path)
    pairs, _ = aligned_files(tmp_path, ["vi", "ir"])
    source = PairedSource(pairs, 64, HomographyConfig(rotation_deg=30))
    grey0 = []
    for seed in range(12):
        pair = source.sample(np.random.default_rng(seed))
        assert pair.source == "paired" and pair.image0.shape == (64, 64, 3)
        is_grey = bool((pair.image0 == pair.image0[..., :1]).all())
        grey0.append(is_grey)
        assert is_grey != bool((pair.image1 == pair.image1[..., :1]).all())  # one of each
        points0, points1 = pair.matches(step=2)
        inner = ((points1 > 1) & (points1 < 62)).all(1)
        assert inner.sum() > 50
        at0 = pair.image0[points0[inner, 1].astype(int), points0[inner, 0].astype(int), 0]
        at1 = bilinear(pair.image1[..., 0], points1[inner]).ravel()
        assert np.abs(255.0 - at0 - at1).mean() < 3.0  # red of one side, inverted in the other
    assert 0 < sum(grey0) < len(grey0)  # infrared as image 0 in some draws, visible in others


def _data(root: Path, **changes) -> dict:
    """DataConfig keys of the written dataset: its pairs with "street" held out, and its
    visible images as the homography source's single images."""
    return {
        "root": str(root),
        "crop": 64,
        "weights": {"homography": 1.0, "paired": 1.0},
        "image_folders": ("vi",),
        "paired": ({"path": ".", "modalities": ["vi", "ir"], "validation": ["street"]},),
        **changes,
    }


def _factory(root: Path, probability: float = 1.0, **changes) -> PairFactory:
    stimulus = StimulusConfig(probability=probability, weights={"edges": 1.0})
    return PairFactory(DataConfig(**_data(root, **changes)), stimulus)


def test_mixture_manifest_and_no_stimulus_on_real_pairs(tmp_path):
    write_dataset(tmp_path)
    factory = _factory(tmp_path)
    (entry,) = factory.manifest["paired"]
    assert entry["split"] == "train" and entry["scenes"] == ["market", "park"]
    assert entry["unmatched"] == ["lonely_0000.png"] and len(entry["pairs"]) == 4
    rng = np.random.default_rng(0)
    drawn = [factory(rng) for _ in range(40)]
    sources = [pair.source for pair, _ in drawn]
    assert 10 < sources.count("paired") < 30 and set(sources) == {"homography", "paired"}
    assert {s for (p, s) in drawn if p.source == "paired"} == {"none"}  # already cross-modal
    assert {s for (p, s) in drawn if p.source == "homography"} == {"edges"}
    # the held-out scenes, and only they, for validation
    held = _factory(tmp_path, paired_split="validation").manifest["paired"][0]
    assert held["scenes"] == ["street"] and len(held["pairs"]) == 2


def test_a_step_depends_on_its_seed_only(tmp_path):
    """What exact resumption needs of the data: a step's pairs do not depend on the draws
    before it (no state in the sources or the factory)."""
    write_dataset(tmp_path)
    fresh, used = _factory(tmp_path, 0.5), _factory(tmp_path, 0.5)
    for step in range(3):
        used(np.random.default_rng([0, step]))
    sources = set()
    for step in range(3, 8):
        a, b = fresh(np.random.default_rng([0, step])), used(np.random.default_rng([0, step]))
        assert a[0].source == b[0].source and a[1] == b[1]
        np.testing.assert_array_equal(a[0].image0, b[0].image0)
        np.testing.assert_array_equal(a[0].image1, b[0].image1)
        np.testing.assert_array_equal(a[0].flow0, b[0].flow0)
        sources.add(a[0].source)
    assert sources == {"homography", "paired"}


class _Stop(Exception):
    pass


def test_interrupted_run_with_paired_pairs_resumes_exactly(tmp_path):
    write_dataset(tmp_path / "data")
    config = {
        "model": TINY_MODEL,
        "data": _data(tmp_path / "data"),
        "stimulus": {"probability": 0.5},
        "optim": {"steps": 5, "batch_size": 2, "warmup_steps": 1, "max_fine_matches": 16},
        "run": {"checkpoint_every": 2, "sample_every": 100},
    }
    path = tmp_path / "paired.json"
    path.write_text(json.dumps(config))
    conf = load_config(path)
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    train(conf, straight)

    def stop_after_3(step, record):
        if step == 3:  # killed mid-way: the last checkpoint is step 2's
            raise _Stop

    with pytest.raises(_Stop):
        train(conf, resumed, progress=stop_after_3)
    train(conf, resumed, resume=True)

    def log(run):
        return [json.loads(line) for line in (run / "train_log.jsonl").read_text().splitlines()]

    a, b = log(straight), log(resumed)
    assert [r["step"] for r in b] == [1, 2, 3, 4, 5]  # step 3 redone once, not repeated
    assert "paired" in {s for r in a for s in r["sources"]}
    losses = ("loss", "coarse", "fine", "subpixel", "gt_matches", "lr")
    for x, y in zip(a, b, strict=True):  # the same batches and the same losses
        assert x["sources"] == y["sources"] and x["stimuli"] == y["stimuli"]
        assert [x[k] for k in losses] == pytest.approx([y[k] for k in losses], abs=1e-5)


def test_irvis_configs_hold_out_whole_scenes_and_align_the_real_pairs(data_dir):
    conf = load_config(ROOT / "configs" / "train" / "tiny-paired-orientation.json")
    (entry,) = conf.data.paired
    pairs, unmatched = aligned_files(data_dir / "train" / entry["path"], entry["modalities"])
    assert len(pairs) == 60 and not unmatched
    held = split_pairs(pairs, entry["validation"], "validation")
    kept = split_pairs(pairs, entry["validation"], "train")
    assert len(held) + len(kept) == 60 and len(held) == 5 * len(entry["validation"])
    assert not {scene_of(a) for a, _ in held} & {scene_of(a) for a, _ in kept}
    # real pairs: the gradients of the two modalities correlate best through the ground
    # truth, not through it moved by 8 px (cross-modal edges correlate weakly at best)
    source = PairedSource(kept, 224, conf.data.homography)
    offsets = np.array([[0, 0], [8, 0], [0, 8], [-8, 0], [0, -8]])
    correlation = np.zeros(len(offsets))
    for seed in range(6):
        pair = source.sample(np.random.default_rng(seed))
        points0, points1 = pair.matches(step=2)
        e0 = edges(pair.image0)[points0[:, 1].astype(int), points0[:, 0].astype(int)]
        e1 = edges(pair.image1)
        correlation += [np.corrcoef(e0, bilinear(e1, points1 + d).ravel())[0, 1] for d in offsets]
    assert correlation[0] > 1.3 * correlation[1:].max()


def edges(image: np.ndarray) -> np.ndarray:
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32)
    grey = cv2.GaussianBlur(grey, (0, 0), 2)
    return np.hypot(cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1))
