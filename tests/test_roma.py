"""MatchAnything-ROMA: golden equivalence per module and end to end with the official code
(reduced model of the fixtures), key manifests of the full-size files, sampling statistics
and memory, checkpoint handling."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from matchers.registry import REGISTRY
from matchers.roma.decoder import classes_to_flow, local_correlation
from matchers.roma.matcher import (
    WEIGHTS,
    RomaMatcher,
    build_network,
    checkpoint_name,
    to_original_pixels,
)
from matchers.roma.network import RomaNetwork, stretch
from matchers.roma.sampling import kernel_density, threshold_balanced
from matchers.weights import WeightsError, convert_checkpoint

REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "reference"
RTOL = 1e-4  # relative to the largest magnitude of the reference tensor
REDUCED = {  # roma_reduced_config.json, and a 2-block ViT-S/14 width DINOv2
    "vit": {"dim": 384, "depth": 2, "heads": 6},
    "medium_dim": 32,
    "coarse_res": 112,
    "upsample_res": 168,
}


def ks_statistic(a, b) -> float:
    """Two-sample Kolmogorov-Smirnov statistic: the largest gap between the two ECDFs."""
    a, b = np.sort(np.asarray(a, np.float64)), np.sort(np.asarray(b, np.float64))
    values = np.concatenate([a, b])
    gap = np.searchsorted(a, values, side="right") / len(a) - np.searchsorted(
        b, values, side="right"
    ) / len(b)
    return float(np.abs(gap).max())


def fixture(name: str) -> dict:
    path = REFERENCE / name
    if not path.exists():
        pytest.skip(f"reference fixtures not found at {REFERENCE}")
    return torch.load(path, weights_only=True)


def weights_of(data: dict) -> dict:
    return {k.removeprefix("weights."): v for k, v in data.items() if k.startswith("weights.")}


@pytest.fixture(scope="module")
def vgg_io():
    return fixture("roma_vgg19bn.pt")


@pytest.fixture(scope="module")
def vit_io():
    return fixture("roma_dinov2_small.pt")


@pytest.fixture(scope="module")
def io():
    return fixture("roma_reduced.pt")


@pytest.fixture(scope="module")
def files(vgg_io, vit_io, io, tmp_path_factory):
    """The reduced model as the two files users hold: a Lightning checkpoint (float16 as
    stored in the fixtures) and a plain DINOv2 state dict."""
    folder = tmp_path_factory.mktemp("roma_weights")
    checkpoint, backbone = folder / "matchanything_roma.ckpt", folder / "dinov2_small.pth"
    torch.save({"state_dict": {**weights_of(vgg_io), **weights_of(io)}}, checkpoint)
    torch.save(weights_of(vit_io), backbone)
    return checkpoint, backbone


@pytest.fixture(scope="module", params=[False, True], ids=["unfused", "fused"])
def network(request, files):
    return build_network(*map(str, files), REDUCED, fuse=request.param)


def assert_close(actual, expected, rtol=RTOL):
    scale = expected.abs().max().clamp_min(1e-12)
    error = ((actual - expected).abs().max() / scale).item()
    assert error < rtol, f"relative error {error:.2e}"


def test_vgg_features_match_the_reference(network, vgg_io):
    with torch.inference_mode():
        features = network.cnn(vgg_io["input"])
    assert sorted(features) == [1, 2, 4, 8]
    for scale, values in features.items():
        assert_close(values, vgg_io[f"out.scale{scale}"])


def test_small_dinov2_matches_the_reference(network, vit_io):
    vit, image = network.dinov2, vit_io["input"]
    with torch.inference_mode():
        assert_close(vit.patch_embed(image), vit_io["patch_embed_out"])
        assert_close(vit.position_table(16, 16), vit_io["pos_embed_interp"], 1e-6)
        tokens = vit.tokens(image)
        normed = vit.norm(tokens)
        patches = vit(image)
    assert_close(tokens, vit_io["x_prenorm"])
    assert_close(normed[:, 0], vit_io["x_norm_clstoken"])
    assert_close(patches.flatten(2).transpose(1, 2), vit_io["x_norm_patchtokens"])


def test_preprocessing_and_coarse_features_match_the_reference(network, io):
    with torch.inference_mode():
        images = torch.stack([stretch(io[f"input.image{i}_rgb"], 112) for i in (0, 1)])
        vit = network.dinov2(images)
        projected = network.decoder.proj["16"](vit)
        fine = network.fine_features(images)
        upsampled = torch.stack([stretch(io[f"input.image{i}_rgb"], 168) for i in (0, 1)])
    assert torch.equal(images, io["pass1.encoder_input"])  # antialiased bicubic, unclamped
    assert torch.equal(upsampled, io["pass2.encoder_input"])
    assert_close(vit, io["pass1.feat16_vit"])
    assert_close(projected, io["pass1.proj16.out"])
    for scale in (8, 4, 2, 1):
        assert_close(fine[scale], io[f"pass1.proj{scale}.out"])


def test_gaussian_process_matches_the_reference(network, io):
    with torch.inference_mode():
        posterior = network.decoder.gps["16"](io["pass1.gp16.in_x"], io["pass1.gp16.in_y"])
    assert_close(posterior, io["pass1.gp16.out"])


def test_embedding_decoder_and_anchor_flow_match_the_reference(network, io):
    with torch.inference_mode():
        cls, certainty = network.decoder.embedding_decoder(
            io["pass1.embdec.in_gp"], io["pass1.embdec.in_feat"]
        )
    assert_close(cls, io["pass1.embdec.out_cls"])
    assert_close(certainty, io["pass1.embdec.out_certainty"])
    torch.testing.assert_close(
        classes_to_flow(io["pass1.embdec.out_cls"]), io["pass1.refiner16.in_flow"]
    )


REFINERS = [(1, 16), (1, 8), (1, 4), (1, 2), (1, 1), (2, 8)]


@pytest.mark.parametrize("step,scale", REFINERS, ids=[f"pass{p}-scale{s}" for p, s in REFINERS])
def test_refiner_matches_the_reference(network, io, step, scale):
    prefix = f"pass{step}.refiner{scale}"
    x = io[f"pass{step}.proj{scale}.out"]
    y = x.flip(0)  # the symmetric batch: [A, B] against [B, A]
    flow, factor = io[f"{prefix}.in_flow"], float(io[f"{prefix}.scale_factor"])
    refiner = network.decoder.conv_refiner[str(scale)]
    with torch.inference_mode():
        if f"{prefix}.block1_input" in io:
            assert_close(refiner.inputs(x, y, flow, factor), io[f"{prefix}.block1_input"])
        delta_flow, delta_certainty = refiner(x, y, flow, factor)
    assert_close(delta_flow, io[f"{prefix}.out_delta_flow"])
    assert_close(delta_certainty, io[f"{prefix}.out_delta_certainty"])


@pytest.mark.parametrize("radius", [0, 2, 7])
def test_local_correlation_equals_sampling_every_grid_point(radius):
    """Against grid_sample at each of the (2r+1)^2 points, with targets inside, on the
    border and far outside the other image (those read zeros)."""
    generator = torch.Generator().manual_seed(radius)
    feat0, feat1 = torch.randn(2, 2, 16, 9, 12, generator=generator)
    flow = torch.rand(2, 2, 9, 12, generator=generator) * 3 - 1.5
    flow[0, :, 0, :4] = torch.tensor([-30.0, 40.0])[:, None]
    expected = []
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            shifted = flow + torch.tensor([2 * dx / 12, 2 * dy / 9])[None, :, None, None]
            sample = F.grid_sample(feat1, shifted.permute(0, 2, 3, 1), align_corners=False)
            expected.append((feat0 * sample).sum(dim=1) / 4)  # sqrt(16)
    torch.testing.assert_close(
        local_correlation(feat0, feat1, flow, radius), torch.stack(expected, dim=1)
    )


def test_full_reduced_inference_matches_the_reference(network, io):
    with torch.inference_mode():
        out = network(io["input.image0_rgb"], io["input.image1_rgb"])
    for step, key in ((1, "coarse"), (2, "upsampled")):
        assert sorted(out[key]) == ([1, 2, 4, 8, 16] if step == 1 else [1, 2, 4, 8])
        for scale, (flow, certainty) in out[key].items():
            assert_close(flow, io[f"pass{step}.decoder_out.scale{scale}.flow"])
            assert_close(certainty, io[f"pass{step}.decoder_out.scale{scale}.certainty"])
    torch.testing.assert_close(out["warp"], io["warp"], atol=1e-5, rtol=0)
    torch.testing.assert_close(out["certainty"], io["certainty"], atol=1e-4, rtol=0)


def test_bf16_autocast_stays_close_to_float32(files, io):
    """The GP stays in float32 (a bf16 kernel matrix is not positive definite)."""
    network = build_network(*map(str, files), REDUCED)
    with torch.inference_mode(), torch.autocast("cpu", torch.bfloat16):
        out = network(io["input.image0_rgb"], io["input.image1_rgb"])
    error = (out["warp"].float() - io["warp"]).abs()
    assert (
        error.median() < 0.01 and (out["certainty"].float() - io["certainty"]).abs().median() < 0.05
    )


def match_rows(kpts0, kpts1):
    table = np.hstack([kpts0, kpts1]).astype(np.float64)
    return table[np.lexsort(table.T[::-1])]


def test_matcher_reproduces_the_official_matches(files, io):
    """Same seed, same draws: our pixels are the official ones - 0.5 (pixel centres)."""
    images = [
        (io[f"input.image{i}_rgb"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        for i in (0, 1)
    ]
    matcher = RomaMatcher(
        weights=str(files[0]),
        dinov2_weights=str(files[1]),
        network=REDUCED,
        seed=int(io["sampling_seed"]),
    )
    stages = []
    matches = matcher.match(*images, progress=lambda f, stage: stages.append(f))
    assert stages == sorted(stages) and stages[-1] == 1.0 and len(stages) >= 6
    expected = match_rows(io["out.mkpts0_f"].numpy(), io["out.mkpts1_f"].numpy()) - 0.5
    ours = match_rows(matches.kpts0, matches.kpts1)
    assert abs(len(ours) - len(expected)) <= 10
    found = np.abs(ours[:, None, :] - expected[None, :, :]).max(axis=2).min(axis=1) < 1e-3
    assert found.mean() > 0.99
    assert matches.warp.shape == (96, 128, 2) and matches.certainty.shape == (96, 128)
    # The dense warp is the official A->B half (168 x 168) resampled to image 0's pixel
    # centres, in image-1 pixels.
    half = io["warp"][:, :168, 2:].permute(2, 0, 1)[None]
    resampled = F.interpolate(half, (96, 128), mode="bilinear", align_corners=False)
    expected_warp = to_original_pixels(resampled[0].permute(1, 2, 0).numpy(), 128, 96)
    np.testing.assert_allclose(matches.warp, expected_warp, atol=2e-3)


def test_pixel_mapping_is_pixel_centred():
    corners = np.array([[-1.0, -1.0], [1.0, 1.0], [-1 + 1 / 128, -1 + 1 / 96]])
    np.testing.assert_allclose(
        to_original_pixels(corners, 128, 96),
        [[-0.5, -0.5], [127.5, 95.5], [0.0, 0.0]],
        atol=1e-6,
    )


# Sampling: the same distribution as the official code's, at a fraction of its memory.


@pytest.fixture(scope="module")
def sampling():
    return fixture("roma_sampling.pt")


def test_density_equals_the_official_all_pairs_estimate(sampling):
    density = kernel_density(sampling["kde.input"], float(sampling["kde.std"]))
    torch.testing.assert_close(density, sampling["kde.density"], rtol=1e-4, atol=1e-4)


def test_sampling_draws_the_reference_distribution(sampling):
    """Two-sample KS distances between our draws (other seeds) and the reference's 5000
    matches, per coordinate and for the density of the picked candidates; uniform
    candidates (no balancing) must fail the density check, so the test can fail."""
    warp, certainty = sampling["warp"], sampling["certainty"]
    reference = sampling["sample.out_matches"].numpy()
    all_density = kernel_density(warp.reshape(-1, 4)[sampling["mn1.indices"]])
    picked = sampling["mn1.indices"][sampling["mn2.indices"]]
    density_of = dict(zip(sampling["mn1.indices"].tolist(), all_density.tolist(), strict=True))
    reference_density = np.array([density_of[i] for i in picked.tolist()])
    ours = threshold_balanced(warp, certainty, 5000, generator=torch.Generator().manual_seed(7))
    assert len(ours) == 5000 and len(set(ours.tolist())) == 5000
    samples = warp.reshape(-1, 4)[ours].numpy()
    for column in range(4):
        assert ks_statistic(samples[:, column], reference[:, column]) < 0.03
    low = certainty.reshape(-1)[ours] <= 0.05
    assert abs(low.sum().item() - 29) < 25  # the reference drew 29 from the low band
    # density of the picks among themselves, ours against the reference's
    ours_density = kernel_density(torch.from_numpy(samples))
    reference_own = kernel_density(torch.from_numpy(reference))
    assert ks_statistic(ours_density.numpy(), reference_own.numpy()) < 0.05
    uniform = torch.randperm(20000, generator=torch.Generator().manual_seed(7))[:5000]
    unbalanced = all_density[uniform].numpy()
    assert ks_statistic(unbalanced, reference_density) > 0.06


def test_density_memory_is_a_fraction_of_the_all_pairs_matrix(sampling):
    """Peak resident memory added by our density on the 20,000 candidates, measured in a
    fresh process, against the official N x N distance matrix alone (1.6 GB)."""
    script = (
        "import resource, sys, torch\n"
        "from matchers.roma.sampling import kernel_density\n"
        f"x = torch.load({str(REFERENCE / 'roma_sampling.pt')!r}, weights_only=True)['kde.input']\n"
        "torch.set_num_threads(1)\n"
        "before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "kernel_density(x)\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before)\n"
    )
    root = Path(__file__).resolve().parents[1]
    result = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        check=True,
        cwd=root,
        env={**os.environ, "PYTHONPATH": str(root), "OMP_NUM_THREADS": "1"},
    )
    ours = int(result.stdout.split()[-1]) * 1024
    all_pairs = 20_000**2 * 4
    print(f"density: {ours / 1e6:.0f} MB peak added vs {all_pairs / 1e9:.1f} GB all pairs")
    assert ours < 0.1 * all_pairs


# Full-size layout: the official files' keys and shapes, without allocating the weights.


def manifest(name: str) -> dict[str, tuple[int, ...]]:
    path = REFERENCE / name
    if not path.exists():
        pytest.skip("reference fixtures absent")
    keys = {}
    for line in path.read_text().splitlines():
        key, shape, _ = line.split("\t")
        keys[key] = tuple(int(v) for v in shape.strip("()").split(",") if v.strip())
    return keys


@pytest.fixture(scope="module")
def full_size():
    with torch.device("meta"):
        return RomaNetwork()


def test_checkpoint_manifest_maps_with_no_missing_or_unexpected_key(full_size):
    official = {checkpoint_name(k): v for k, v in manifest("roma_keys.txt").items()}
    ours = {k: tuple(v.shape) for k, v in full_size.trained_modules().state_dict().items()}
    assert len(official) == 603 and ours == official
    config = json.loads((REFERENCE / "roma_config.json").read_text())["model"]
    assert full_size.conf["vit"]["dim"] == config["coarse_feat_dim"]
    assert full_size.conf["medium_dim"] == config["medium_feat_dim"]


def test_dinov2_manifest_loads_with_no_missing_or_unexpected_key(full_size):
    official = manifest("dinov2_vitl14_keys.txt")
    ours = {k: tuple(v.shape) for k, v in full_size.dinov2.state_dict().items()}
    assert len(official) == 343 and ours == official
    assert sum(p.numel() for p in full_size.dinov2.parameters()) == 304_368_640


# Checkpoint handling: layouts, both files named when missing, mismatches listed.


def test_accepts_lightning_plain_and_safetensors_layouts(files, tmp_path):
    checkpoint, backbone = files
    lightning = torch.load(checkpoint, weights_only=True)["state_dict"]
    plain = tmp_path / "plain.pth"
    torch.save({k.removeprefix("matcher.model."): v for k, v in lightning.items()}, plain)
    safetensors = tmp_path / "roma.safetensors"
    assert convert_checkpoint(checkpoint, safetensors) == len(lightning)
    reference = build_network(str(checkpoint), str(backbone), REDUCED).state_dict()
    for path in (plain, safetensors):
        loaded = build_network(str(path), str(backbone), REDUCED).state_dict()
        assert all(torch.equal(loaded[k], reference[k]) for k in reference)


def test_missing_files_are_named_separately(tmp_path, monkeypatch, files):
    monkeypatch.setenv("MATCHANYTHING_CACHE", str(tmp_path))
    for spec in WEIGHTS.specs:
        monkeypatch.delenv(spec.env_var, raising=False)
    with pytest.raises(WeightsError) as error:
        RomaMatcher()
    message = str(error.value)
    assert "(1) matchanything_roma.ckpt not found" in message
    assert "(2) dinov2_vitl14_pretrain.pth not found" in message
    for text in (
        "MATCHANYTHING_ROMA_WEIGHTS",
        "MATCHANYTHING_DINOV2_WEIGHTS",
        str(tmp_path / "matchanything_roma.ckpt"),
        str(tmp_path / "dinov2_vitl14_pretrain.pth"),
        "zju3dv/MatchAnything",
        "dl.fbaipublicfiles.com/dinov2",
    ):
        assert text in message
    assert REGISTRY["matchanything-roma"].missing_weights() == message
    monkeypatch.setenv("MATCHANYTHING_ROMA_WEIGHTS", str(files[0]))
    with pytest.raises(WeightsError) as error:
        build_network(conf=REDUCED)
    assert "(1) dinov2_vitl14_pretrain.pth not found" in str(error.value)
    assert "matchanything_roma.ckpt not found" not in str(error.value)


def test_swapped_files_list_the_mismatch(files):
    checkpoint, backbone = files
    with pytest.raises(WeightsError, match="does not fit ModuleDict: .* missing .* unexpected"):
        build_network(str(backbone), str(checkpoint), REDUCED)


# The app and the CLI: a warning before the long run, progress, the certainty heat map.


def test_slow_matchers_are_announced():
    from matchers import views

    roma, sift = REGISTRY["matchanything-roma"], REGISTRY["sift"]
    assert roma.kind == "dense" and roma.cpu_seconds > 10
    assert "s per pair on a CPU" in views.slow_warning(roma)
    assert "4 times here" in views.slow_warning(roma, 4)
    assert views.slow_warning(sift) is None and views.matcher_note(sift) == sift.description


@pytest.fixture(scope="module")
def pair_files(io, tmp_path_factory):
    from PIL import Image

    folder = tmp_path_factory.mktemp("roma_pair")
    paths = []
    for i in (0, 1):
        rgb = (io[f"input.image{i}_rgb"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        paths.append(folder / f"graf{i}.png")
        Image.fromarray(rgb).save(paths[-1])
    return paths


def test_pipeline_reports_progress_and_shows_certainty(files, pair_files):
    from matchers import views
    from matchers.geometry import EstimatorOptions
    from matchers.imageio import load_image
    from matchers.pipeline import match_pair
    from matchers.settings import MatchSettings

    matcher = RomaMatcher(weights=str(files[0]), dinov2_weights=str(files[1]), network=REDUCED)
    images = [load_image(path) for path in pair_files]
    stages = []
    outcome = match_pair(
        *images,
        matcher,
        # as matched: the random-weight fixture's matches are not kept by the verification
        MatchSettings(
            "matchanything-roma", estimator=EstimatorOptions("homography"), prealign="none"
        ),
        progress=lambda fraction, stage: stages.append((fraction, stage)),
    )
    assert [f for f, _ in stages] == sorted(f for f, _ in stages) and stages[-1][0] == 1.0
    assert any("DINOv2" in stage for _, stage in stages)
    assert outcome.matches.is_dense and len(outcome.matches) > 1000
    heat = views.certainty_view(outcome)
    assert heat.shape[1] == 128 and heat.shape[0] > 96  # overlay + colour bar


def test_cli_prints_the_expected_and_the_measured_time_per_pair(files, pair_files, tmp_path):
    from app.cli import main

    root = Path(__file__).resolve().parents[1]
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "app.cli",
            "match",
            *map(str, pair_files),
            "--matcher",
            "matchanything-roma",
            "--set",
            f"weights={files[0]}",
            "--set",
            f"dinov2_weights={files[1]}",
            "--set",
            f"network={json.dumps(REDUCED)}",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        cwd=root,
        env={**os.environ, "PYTHONPATH": str(root), "OMP_NUM_THREADS": "1"},
    )
    assert result.returncode == 0, result.stderr
    assert "about 45 s per pair on a CPU" in result.stdout
    assert " s per pair)" in result.stdout and "matches (matchanything-roma" in result.stdout
    assert (tmp_path / "matches.csv").exists()
    assert main(["list"]) == 0
