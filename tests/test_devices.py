"""Devices: the one resolution of ``auto|cpu|cuda|mps``, the clear refusal of a missing GPU,
models that create no tensor on a fixed device, and the cache keyed on the device."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import textured_image
from PIL import Image

from app.cli import main
from matchers import devices
from matchers.devices import DeviceError, autocast, resolve_device
from matchers.registry import MatcherCache

REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "reference"
REDUCED = {
    "vit": {"dim": 384, "depth": 2, "heads": 6},
    "medium_dim": 32,
    "coarse_res": 112,
    "upsample_res": 168,
}


def test_auto_takes_cuda_then_mps_then_cpu(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(devices, "_mps_available", lambda: True)
    assert resolve_device("auto") == torch.device("cuda")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("mps")
    monkeypatch.setattr(devices, "_mps_available", lambda: False)
    assert resolve_device("auto") == resolve_device(None) == torch.device("cpu")
    assert resolve_device("cpu") == torch.device("cpu")


def test_a_missing_device_is_a_one_line_error(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(devices, "_mps_available", lambda: False)
    for name, words in (("cuda", "no CUDA GPU"), ("mps", "MPS"), ("tpu", "unknown device")):
        with pytest.raises(DeviceError, match=words) as error:
            resolve_device(name)
        assert "\n" not in str(error.value)


def test_cli_device_cuda_without_cuda_exits_with_a_message(monkeypatch, tmp_path):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    paths = [tmp_path / "a.png", tmp_path / "b.png"]
    for seed, path in enumerate(paths):
        Image.fromarray(textured_image(64, 64, seed)).save(path)
    commands = [
        ["match", *map(str, paths), "--device", "cuda"],
        ["eval", str(tmp_path), "--device", "cuda"],
        ["tracks", str(tmp_path), "--out", str(tmp_path / "t"), "--device", "cuda"],
        ["train", "config.json", "--out", str(tmp_path / "run"), "--device", "cuda"],
    ]
    for argv in commands:
        with pytest.raises(SystemExit) as exit_:
            main(argv)
        message = str(exit_.value.code)
        assert message.startswith("error: --device cuda: ") and "\n" not in message, argv


def test_autocast_follows_the_official_precision():
    with autocast(torch.device("cpu"), amp=True):  # fp16 only on CUDA
        assert not torch.is_autocast_enabled("cpu")
    with autocast(torch.device("cpu"), amp=True, bf16=True):
        assert torch.get_autocast_dtype("cpu") == torch.bfloat16


def on_meta_default(matcher, image0, image1):
    """Match once normally and once with every tensor created without an explicit device
    landing on the meta device: a model that creates one (instead of on its input's device)
    fails or changes its output, as it would on a GPU."""
    expected = matcher.match(image0, image1)
    with torch.device("meta"):
        found = matcher.match(image0, image1)
    return expected, found


def test_eloftr_creates_no_tensor_on_a_fixed_device():
    from matchers.eloftr import ELoFTRMatcher

    checkpoint = REFERENCE / "eloftr_random.ckpt"
    if not checkpoint.exists():
        pytest.skip("reference fixtures absent")
    io = torch.load(REFERENCE / "eloftr_io.pt", weights_only=True)
    grey = [(io[k][0, 0].numpy() * 255).round().astype(np.uint8) for k in ("image0", "image1")]
    for fuse in (False, True):
        matcher = ELoFTRMatcher(
            weights=str(checkpoint), resize_max=300, match_threshold=0.01, fuse_repvgg=fuse
        )
        expected, found = on_meta_default(matcher, grey[0][:250, :300], grey[1][:250, :300])
        assert len(expected) > 20
        np.testing.assert_array_equal(found.kpts1, expected.kpts1)


def test_roma_creates_no_tensor_on_a_fixed_device(tmp_path):
    from matchers.roma.matcher import RomaMatcher

    def weights_of(name):
        path = REFERENCE / name
        if not path.exists():
            pytest.skip("reference fixtures absent")
        data = torch.load(path, weights_only=True)
        return {k.removeprefix("weights."): v for k, v in data.items() if k.startswith("weights.")}

    checkpoint, backbone = tmp_path / "roma.ckpt", tmp_path / "dinov2.pth"
    torch.save({**weights_of("roma_vgg19bn.pt"), **weights_of("roma_reduced.pt")}, checkpoint)
    torch.save(weights_of("roma_dinov2_small.pt"), backbone)
    matcher = RomaMatcher(
        weights=str(checkpoint), dinov2_weights=str(backbone), network=REDUCED, num_samples=500
    )
    expected, found = on_meta_default(
        matcher, textured_image(96, 128, 1), textured_image(96, 128, 2)
    )
    assert len(expected) > 100
    np.testing.assert_array_equal(found.kpts1, expected.kpts1)
    np.testing.assert_array_equal(found.certainty, expected.certainty)


def test_the_cache_keys_on_the_resolved_device(monkeypatch):
    cache = MatcherCache()
    first = cache.get("eloftr-tiny")
    assert cache.get("eloftr-tiny", device="cpu") is first
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(devices, "_mps_available", lambda: False)
    assert cache.get("eloftr-tiny", device="auto") is first
    assert cache.loads == 1 and str(first.device) == "cpu"
    assert all(("device", "'cpu'") in key[1] for key in cache._items)
    assert MatcherCache(device="auto").get("eloftr-tiny").device == torch.device("cpu")


def test_gpu_memory_is_handed_back_when_a_model_leaves_the_cache(monkeypatch):
    class OnGpu:
        device = torch.device("cuda", 0)

        def memory_bytes(self):
            return 0

    released = []
    monkeypatch.setattr("matchers.registry.create_matcher", lambda name, **options: OnGpu())
    monkeypatch.setattr(devices, "release_memory", lambda found: released.append(set(found)))
    monkeypatch.setattr(devices, "resolve_device", lambda name: torch.device("cuda", 0))
    cache = MatcherCache(capacity=1)
    cache.get("eloftr-tiny", weights="a")
    assert not released
    cache.get("eloftr-tiny", weights="b")  # evicts the first
    assert released == [{"cuda:0"}]


def test_the_summary_names_the_device():
    from matchers import create_matcher, load_image, views
    from matchers.pipeline import match_pair, reestimate, summary_line
    from matchers.settings import MatchSettings

    buffer = io.BytesIO()
    Image.fromarray(textured_image(200, 240, seed=1)).save(buffer, format="PNG")
    images = [load_image(buffer.getvalue(), name=name) for name in ("a.png", "b.png")]
    settings = MatchSettings("sift", prealign="none")
    outcome = match_pair(*images, create_matcher("sift"), settings)
    assert outcome.device == "cpu"
    assert "(sift on cpu, " in summary_line(outcome)
    assert "with `sift` on cpu in " in views.info_markdown(outcome)
    assert reestimate(outcome, settings.with_estimator(model="homography")).device == "cpu"
