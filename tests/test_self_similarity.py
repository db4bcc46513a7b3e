"""The MIND-style self-similarity input layer: its shape and range, its invariance to
contrast inversion and monotonic remaps, that it encodes edge direction (which MIND's 2D
four-neighbourhood cannot at 45 deg), and that an untrained model builds, matches, trains
and round-trips through safetensors with every input layer."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from helpers import TINY_MODEL

from matchers.eloftr import ELoFTR, build_model
from matchers.eloftr.backbone import SelfSimilarity

INPUT_CHANNELS = {
    "grey": 1,
    "orientation": 3,
    "self_similarity": 6,
    "orientation+self_similarity": 9,
}


def texture(seed: int, size: int = 128) -> torch.Tensor:
    """(1, 1, size, size) smooth random grey texture in [0.1, 0.9] (features ~8 px)."""
    rng = np.random.default_rng(seed)
    noise = rng.random((size // 8, size // 8)).astype(np.float32)
    image = cv2.resize(noise, (size, size), interpolation=cv2.INTER_CUBIC)
    image = (image - image.min()) / np.ptp(image)
    return torch.from_numpy(0.1 + 0.8 * image)[None, None]


def edge(normal_deg: float, dark: float = 0.2, bright: float = 0.8) -> torch.Tensor:
    """(1, 1, 64, 64) soft straight edge through the centre, its normal at ``normal_deg``."""
    angle = np.radians(normal_deg)
    ys, xs = torch.meshgrid(torch.arange(64.0), torch.arange(64.0), indexing="ij")
    side = (xs - 31.5) * np.cos(angle) + (ys - 31.5) * np.sin(angle)
    return (dark + (bright - dark) * torch.sigmoid(side / 2.0))[None, None]


def distance(a: torch.Tensor, b: torch.Tensor) -> float:
    """Mean absolute difference of two images' descriptors away from the border."""
    layer = SelfSimilarity()
    return (layer(a) - layer(b))[..., 8:-8, 8:-8].abs().mean().item()


def test_shape_range_and_float32_under_autocast():
    layer = SelfSimilarity()
    image = torch.rand(2, 1, 48, 64)
    out = layer(image)
    assert out.shape == (2, 6, 48, 64) and out.dtype == torch.float32
    assert (out > 0).all() and (out <= 1).all()
    torch.testing.assert_close(out.amax(dim=1), torch.ones(2, 48, 64))  # MIND's max norm
    with torch.autocast("cpu", dtype=torch.bfloat16):
        autocast = layer(image)
    assert autocast.dtype == torch.float32
    torch.testing.assert_close(autocast, out)
    flat = layer(torch.full((1, 1, 32, 32), 0.5))  # no variance at all: finite, uniform
    assert torch.isfinite(flat).all() and (flat == 1).all()
    assert not list(layer.state_dict())  # fixed: nothing to learn or to load


def test_invariant_to_contrast_inversion_and_monotonic_remaps():
    image = texture(0)
    # what "different" means: the same texture moved by 3 px, another texture
    moved = distance(image, torch.roll(image, 3, dims=3))
    assert moved > 0.15 and distance(image, texture(1)) > moved
    assert distance(image, 1 - image) < 1e-5  # squared differences: exactly blind to polarity
    for remapped in (image**0.5, image**2.0, 1 - image**2.0, torch.sigmoid(8 * (image - 0.5))):
        assert distance(image, remapped) < 0.15 * moved
    # the grey image itself is far from invariant
    assert (image - image**2.0).abs().mean() > 0.1


def test_encodes_edge_direction_at_every_angle():
    layer = SelfSimilarity()

    def at_centre(normal_deg: float) -> torch.Tensor:
        return layer(edge(normal_deg))[0, :, 32, 32]

    # channel k looks k * 60 deg away: the distance along the edge is the smallest (1), the
    # one across it the largest; neighbours k and k + 3 are opposite, so both agree
    for normal, along, across in ((90, 0, 1), (150, 1, 2), (30, 2, 0)):
        descriptor = at_centre(normal)
        assert descriptor[[along, along + 3]].min() > 0.95, normal
        assert descriptor[[across, across + 3]].max() < 0.3, normal
    # 45 and 135 deg differ (the four-neighbourhood gives both four equal distances)
    assert (at_centre(45) - at_centre(135)).abs().max() > 0.5
    # polarity and contrast do not change it (up to rounding where the edge has faded)
    for dark, bright in ((0.8, 0.2), (0.45, 0.55)):
        torch.testing.assert_close(
            layer(edge(45, dark, bright)), layer(edge(45)), atol=1e-3, rtol=0
        )


@pytest.mark.parametrize("name", sorted(INPUT_CHANNELS))
def test_untrained_model_matches_trains_and_round_trips_with_each_input(name, tmp_path):
    from pretrain.train import export_weights

    torch.manual_seed(0)
    model = ELoFTR({**TINY_MODEL, "input": name}).train()
    assert model.backbone.layer0.rbr_dense.conv.in_channels == INPUT_CHANNELS[name]
    images = texture(2, 64), texture(3, 64)
    ids = torch.tensor([0]), torch.tensor([27]), torch.tensor([28])
    out = model.supervised(*images, *ids)
    (out["conf_matrix"].sum() + out["subpix_offset"].sum()).backward()
    assert model.backbone.layer0.rbr_dense.conv.weight.grad.abs().sum() > 0
    model.eval()
    with torch.no_grad():
        matches = model(*images, threshold=0.01)
    assert matches["mkpts0_f"].shape[1] == 2 and torch.isfinite(matches["mkpts0_f"]).all()
    export_weights(model, tmp_path / "model.safetensors")
    loaded = build_model(tmp_path / "model.safetensors", fuse=True)
    assert loaded.conf["input"] == name
    with torch.no_grad():
        torch.testing.assert_close(
            loaded.encode(*images)[0], model.encode(*images)[0], atol=1e-4, rtol=1e-4
        )


def test_unknown_inputs_are_refused():
    for name in ("colour", "orientation+colour", "orientation+"):
        with pytest.raises(ValueError, match="unknown input"):
            ELoFTR({**TINY_MODEL, "input": name})
