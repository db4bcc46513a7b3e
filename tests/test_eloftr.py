"""MatchAnything-ELoFTR: golden equivalence with the official code, checkpoint handling."""

import os
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from PIL import Image

from matchers.eloftr import (
    OFFICIAL_OFFSET,
    WEIGHTS,
    ELoFTR,
    ELoFTRMatcher,
    OrientationField,
    build_model,
    coarse_confidence,
    fine_windows,
)
from matchers.eloftr import matching as eloftr_matching
from matchers.registry import REGISTRY
from matchers.weights import WeightsError, convert_checkpoint, read_state_dict

REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "reference"
CHECKPOINT = REFERENCE / "eloftr_random.ckpt"
RTOL = 1e-4  # relative to the largest magnitude of the reference tensor


@pytest.fixture(scope="module")
def io():
    if not CHECKPOINT.exists():
        pytest.skip(f"reference fixtures not found at {REFERENCE}")
    return torch.load(REFERENCE / "eloftr_io.pt", weights_only=True)


@pytest.fixture(scope="module", params=[False, True], ids=["unfused", "fused"])
def model(request, io):
    return build_model(CHECKPOINT, fuse=request.param)


def assert_close(actual, expected, rtol=RTOL):
    scale = expected.abs().max().clamp_min(1e-12)
    assert ((actual - expected).abs().max() / scale).item() < rtol


def test_backbone_and_transformer_match_the_reference(model, io):
    with torch.inference_mode():
        coarse, x2, _ = model.backbone(torch.cat([io["image0"], io["image1"]]))
        out0, out1 = model.loftr_coarse(*coarse.chunk(2))
    assert_close(coarse, io["backbone.feats_c"])
    assert_close(x2, io["backbone.feats_x2"])
    assert_close(out0, io["coarse_tr.out0"])
    assert_close(out1, io["coarse_tr.out1"])


@pytest.mark.parametrize("run,threshold", [("a", 0.1), ("b", 0.002)])
def test_matches_equal_the_reference(model, io, run, threshold):
    with torch.inference_mode():
        out = model(io["image0"], io["image1"], threshold)
        c0, c1, _, _ = model.encode(io["image0"], io["image1"])
    assert_close(coarse_confidence(c0, c1, 0.1), io["conf_matrix"])
    for key in ("b_ids", "i_ids", "j_ids"):
        assert torch.equal(out[key], io[f"{run}.{key}"])
    for ours, theirs in [
        ("mkpts0_c", "mkpts0_c"),
        ("mkpts1_c", "mkpts1_c"),
        ("stage1_mkpts0", "fine_stage1_mkpts0"),
        ("stage1_mkpts1", "fine_stage1_mkpts1"),
        ("subpix_offset", "fine_subpix_offset"),
        ("mkpts0_f", "mkpts0_f"),
        ("mkpts1_f", "mkpts1_f"),
        ("mconf", "mconf"),
    ]:
        torch.testing.assert_close(out[ours], io[f"{run}.{theirs}"], atol=1e-3, rtol=RTOL)


def test_fine_windows_equal_the_reference(io):
    model = build_model(CHECKPOINT, fuse=False)
    with torch.inference_mode():
        out = model(io["image0"], io["image1"], 0.1)
        coarse, x2, x1 = model.backbone(torch.cat([io["image0"], io["image1"]]))
        c0, c1 = model.loftr_coarse(*coarse.chunk(2))
        fine0 = model.fine_preprocess(c0 / 16, x2[:1], x1[:1])
        fine1 = model.fine_preprocess(c1 / 16, x2[1:], x1[1:])
        win0, win1 = fine_windows(fine0, fine1, out, 8)
    assert_close(win0, io["a.fine_win0"])
    assert_close(win1, io["a.fine_win1"])


def test_fpn_on_windows_equals_the_full_maps(model, io):
    """The FPN on matched cells' windows only gives the full maps' windows (run b's 233
    matches, all two cells inside the border)."""
    coarse = {key: io[f"b.{key}"] for key in ("b_ids", "i_ids", "j_ids")}
    with torch.inference_mode():
        _, _, levels = model._encode(io["image0"], io["image1"])
        expected = fine_windows(*model._fine_maps(levels), coarse, 8)
        ids_of = (coarse["i_ids"], coarse["j_ids"])
        for level, ids, full in zip(levels, ids_of, expected, strict=True):
            windows = model.fine_preprocess.windows(*level, ids * 0, ids // 40, ids % 40)
            if full.shape[1] == 64:  # image 0: the cell itself, inside the one-pixel ring
                windows = windows[..., 1:-1, 1:-1]
            assert_close(windows.flatten(2).transpose(1, 2), full, 1e-5)


def test_padding_with_masks_equals_the_reference(model, io):
    padded = [F.pad(io[k], (0, 0, 0, 64)) for k in ("image0", "image1")]
    with torch.inference_mode():
        out = model(*padded, 0.002, io["c.mask0"], io["c.mask1"])
    assert torch.equal(out["i_ids"], io["c.i_ids"]) and torch.equal(out["j_ids"], io["c.j_ids"])
    torch.testing.assert_close(out["mkpts1_f"], io["c.mkpts1_f"], atol=1e-3, rtol=RTOL)


@pytest.mark.parametrize("spread", [1.0, 400.0], ids=["real-like", "one-row-far-off"])
def test_thresholded_dual_softmax_equals_the_dense_matrix(monkeypatch, spread):
    """Blocks of 7 rows; with one row ~1000 logits off, the one-pass column sums underflow
    and the exact column log-sum-exp takes over for the candidates' columns."""
    monkeypatch.setattr(eloftr_matching, "COARSE_BLOCK", 7 * 250)
    exact_columns = []
    column_lse = eloftr_matching._column_lse
    monkeypatch.setattr(
        eloftr_matching,
        "_column_lse",
        lambda f0, f1, t: exact_columns.append(len(f1)) or column_lse(f0, f1, t),
    )
    torch.manual_seed(0)
    f0 = torch.randn(300, 16)
    f1 = f0[torch.randperm(300)[:250]] + 0.3 * torch.randn(250, 16)
    f0[7] *= -spread
    for threshold in (0.1, 0.01):
        i, j, value = eloftr_matching.dual_softmax_above(f0, f1, 0.1, threshold)
        dense = coarse_confidence(f0.T[None, :, :, None], f1.T[None, :, :, None], 0.1)[0]
        expected = torch.where(dense > threshold)
        assert len(i) > 20
        assert torch.equal(i, expected[0]) and torch.equal(j, expected[1])
        torch.testing.assert_close(value, dense[expected], rtol=1e-4, atol=1e-6)
    assert bool(exact_columns) == (spread > 1)


def test_mutual_check_is_optional(io):
    model = build_model(CHECKPOINT)
    with torch.inference_mode():
        loose = model(io["image0"], io["image1"], 0.002)
        mutual = model(io["image0"], io["image1"], 0.002, mutual=True)
        c0, c1, _, _ = model.encode(io["image0"], io["image1"])
    dense = coarse_confidence(c0, c1, 0.1)[0]
    best = (dense == dense.amax(dim=1, keepdim=True)) & (dense == dense.amax(dim=0, keepdim=True))
    expected = torch.where(best & (dense > 0.002))
    assert len(mutual["i_ids"]) < len(loose["i_ids"])
    inside = set(zip(mutual["i_ids"].tolist(), mutual["j_ids"].tolist(), strict=True))
    assert inside <= set(zip(*(e.tolist() for e in expected), strict=True))  # less the border
    assert len(inside) > 0.5 * len(expected[0])


def test_key_manifest_loads_with_no_missing_or_unexpected_key():
    manifest = REFERENCE / "eloftr_keys.txt"
    if not manifest.exists():
        pytest.skip("reference fixtures absent")
    official = {}
    for line in manifest.read_text().splitlines():
        name, shape, _ = line.split("\t")
        official[name.removeprefix("matcher.")] = tuple(
            int(v) for v in shape.strip("()").split(",") if v.strip()
        )
    ours = {k: tuple(v.shape) for k, v in ELoFTR().state_dict().items()}
    assert ours == official
    assert sum(p.numel() for p in ELoFTR().parameters()) == 16_025_216


def rows(kpts0, kpts1):
    """Matches as sorted (x0, y0, x1, y1) rows, to compare sets regardless of order."""
    table = np.hstack([kpts0, kpts1]).astype(np.float64)
    return table[np.lexsort(table.T[::-1])]


def test_matcher_maps_to_original_pixels(io):
    """Wrapper output = network output + 3.5, then the resize mapping, in original pixels."""
    model = build_model(CHECKPOINT)
    with torch.inference_mode():
        raw = model(io["image0"], io["image1"], 0.01)
    expected = rows(raw["mkpts0_f"].numpy(), raw["mkpts1_f"].numpy()) + OFFICIAL_OFFSET
    assert len(expected) > 20
    grey = [(io[k][0, 0].numpy() * 255).round().astype(np.uint8) for k in ("image0", "image1")]
    matcher = ELoFTRMatcher(weights=str(CHECKPOINT), resize_max=320, match_threshold=0.01)
    same = matcher.match(*grey)
    np.testing.assert_allclose(rows(same.kpts0, same.kpts1), expected, atol=1e-4)
    big = [np.repeat(np.repeat(g, 2, 0), 2, 1) for g in grey]  # 640x512: the network sees 320x256
    doubled = matcher.match(*big)
    np.testing.assert_allclose(
        rows(doubled.kpts0, doubled.kpts1), (expected + 0.5) * 2 - 0.5, atol=0.1
    )


def test_matcher_pads_odd_sizes_and_keeps_matches_inside(io):
    grey = [
        (io[k][0, 0].numpy() * 255).round().astype(np.uint8)[:250, :300]
        for k in ("image0", "image1")
    ]
    matches = ELoFTRMatcher(weights=str(CHECKPOINT), resize_max=300, match_threshold=0.01).match(
        *grey
    )
    assert len(matches) > 20
    for points in (matches.kpts0, matches.kpts1):
        assert (points >= -0.5).all() and (points[:, 0] < 300).all() and (points[:, 1] < 250).all()


# Checkpoint handling: layouts, search order and every refusal has a clear message.


def test_accepts_lightning_plain_and_safetensors_layouts(io, tmp_path):
    lightning = read_state_dict(CHECKPOINT)
    plain = tmp_path / "plain.pth"
    torch.save({k.removeprefix("matcher."): v for k, v in lightning.items()}, plain)
    safetensors = tmp_path / "eloftr.safetensors"
    assert convert_checkpoint(CHECKPOINT, safetensors) == 447
    reference = build_model(CHECKPOINT).state_dict()
    for path in (plain, safetensors):
        loaded = build_model(path).state_dict()
        assert all(torch.equal(loaded[k], reference[k]) for k in reference)


def test_search_order_explicit_then_environment_then_cache(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / WEIGHTS.filename).write_bytes(b"x")
    env_file = tmp_path / "env.ckpt"
    env_file.write_bytes(b"x")
    explicit = tmp_path / "explicit.ckpt"
    explicit.write_bytes(b"x")
    monkeypatch.setenv("MATCHANYTHING_CACHE", str(cache))
    monkeypatch.delenv(WEIGHTS.env_var, raising=False)
    assert WEIGHTS.locate() == cache / WEIGHTS.filename
    monkeypatch.setenv(WEIGHTS.env_var, str(env_file))
    assert WEIGHTS.locate() == env_file
    assert WEIGHTS.locate(explicit) == explicit


def test_missing_checkpoint_says_which_file_goes_where(tmp_path, monkeypatch):
    monkeypatch.setenv("MATCHANYTHING_CACHE", str(tmp_path))
    monkeypatch.delenv(WEIGHTS.env_var, raising=False)
    with pytest.raises(WeightsError) as error:
        ELoFTRMatcher()
    message = str(error.value)
    assert "matchanything_eloftr.ckpt not found" in message and str(tmp_path) in message
    assert "zju3dv/MatchAnything" in message and "Hugging Face" in message
    assert WEIGHTS.env_var in message
    assert REGISTRY["matchanything-eloftr"].missing_weights() == message
    monkeypatch.setenv(WEIGHTS.env_var, str(tmp_path / "nope.ckpt"))
    with pytest.raises(WeightsError, match="does not exist"):
        build_model()


def test_truncated_checkpoint(tmp_path):
    if not CHECKPOINT.exists():
        pytest.skip("reference fixtures absent")
    truncated = tmp_path / "truncated.ckpt"
    truncated.write_bytes(CHECKPOINT.read_bytes()[:1_000_000])
    with pytest.raises(WeightsError, match="truncated or not a checkpoint"):
        build_model(truncated)


def test_wrong_architecture_lists_the_mismatch(tmp_path):
    other = torch.nn.Sequential(torch.nn.Conv2d(1, 8, 3), torch.nn.BatchNorm2d(8))
    path = tmp_path / "other.pth"
    torch.save({"state_dict": {f"matcher.{k}": v for k, v in other.state_dict().items()}}, path)
    with pytest.raises(WeightsError, match="does not fit ELoFTR: 447 missing .* unexpected"):
        build_model(path)
    state = ELoFTR().state_dict()
    state["loftr_coarse.layers.0.q_proj.weight"] = torch.zeros(128, 256)
    torch.save(state, path)
    with pytest.raises(
        WeightsError, match="1 of another shape \\(loftr_coarse.layers.0.q_proj.weight"
    ):
        build_model(path)


class Payload:
    def __reduce__(self):
        return (os.system, ("echo pwned",))


def test_pickled_payload_is_refused(tmp_path):
    path = tmp_path / "evil.ckpt"
    torch.save({"state_dict": {}, "surprise": Payload()}, path)
    with pytest.raises(WeightsError, match="pickled Python objects"):
        build_model(path)


def test_not_a_checkpoint_at_all(tmp_path):
    path = tmp_path / "image.ckpt"
    Image.fromarray(np.zeros((4, 4), np.uint8)).save(path, format="PNG")
    with pytest.raises(WeightsError):
        build_model(path)


def _edge_image(angle: float, dark: float = 0.2, bright: float = 0.8) -> torch.Tensor:
    """A 64x64 image split by a soft straight edge through its centre whose normal has
    direction ``angle``."""
    ys, xs = torch.meshgrid(torch.arange(64.0), torch.arange(64.0), indexing="ij")
    side = (xs - 31.5) * np.cos(angle) + (ys - 31.5) * np.sin(angle)
    return (dark + (bright - dark) * torch.sigmoid(side / 2.0))[None, None]


@pytest.mark.parametrize("angle", [0.0, 0.6, 2.0, -1.1])
def test_orientation_input_encodes_the_doubled_edge_angle(angle):
    layer = OrientationField()
    field = layer(_edge_image(angle))[0, :, 32, 32]
    magnitude, cos2, sin2 = field.tolist()
    assert magnitude > 1.0
    np.testing.assert_allclose(
        [cos2 / magnitude, sin2 / magnitude], [np.cos(2 * angle), np.sin(2 * angle)], atol=0.02
    )
    # contrast polarity and scale do not change it
    inverted = layer(_edge_image(angle, dark=0.8, bright=0.2))[0, :, 32, 32]
    fainter = layer(_edge_image(angle, dark=0.45, bright=0.55))[0, :, 32, 32]
    torch.testing.assert_close(inverted, field, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(fainter, field, atol=0.05, rtol=0.05)
    # a flat image gives no field
    assert layer(torch.full((1, 1, 64, 64), 0.5)).abs().max() < 1e-3


def test_orientation_model_round_trips_through_safetensors(tmp_path):
    from pretrain.train import export_weights

    conf = {
        "input": "orientation",
        "block_dims": (8, 16, 32),
        "stage_blocks": (1, 1, 1, 1),
        "d_model": 32,
        "nhead": 2,
        "layers": ("self", "cross"),
        "npe": (64, 64, 64, 64),
    }
    torch.manual_seed(0)
    model = ELoFTR(conf).eval()
    assert model.backbone.layer0.rbr_dense.conv.in_channels == 3
    export_weights(model, tmp_path / "model.safetensors")
    loaded = build_model(tmp_path / "model.safetensors", fuse=True)
    assert loaded.conf["input"] == "orientation"
    images = torch.rand(1, 1, 64, 64), torch.rand(1, 1, 64, 64)
    with torch.no_grad():
        a = model.encode(*images)[0]
        b = loaded.encode(*images)[0]
    torch.testing.assert_close(a, b, atol=1e-4, rtol=1e-4)
    with pytest.raises(ValueError, match="unknown input"):
        ELoFTR({**conf, "input": "colour"})
