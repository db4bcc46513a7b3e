"""The pre-training data engine: each source's ground truth against independent geometry,
the mixture's weights, the stimuli and the supervision built from flows."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pretrain.depth import DepthSource, DepthWarpConfig, RGBDFrame, depth_flow
from pretrain.homography import HomographyConfig, homography_pair, sample_homography
from pretrain.mixture import MixtureSampler
from pretrain.pair import TrainPair, points_flow
from pretrain.stimulus import GENERATORS, Stimulus, resolve
from pretrain.supervision import coarse_matches, fine_targets


def texture(height: int, width: int, seed: int = 0) -> np.ndarray:
    """Smooth random RGB texture (features ~20 px, so resampling it stays accurate)."""
    rng = np.random.default_rng(seed)
    noise = rng.random((height // 20, width // 20, 3)).astype(np.float32)
    image = cv2.resize(noise, (width, height), interpolation=cv2.INTER_CUBIC)
    image = (image - image.min()) / np.ptp(image)
    return (image * 255).astype(np.uint8)


def bilinear(image: np.ndarray, points: np.ndarray) -> np.ndarray:
    maps = points.astype(np.float32).reshape(-1, 1, 2)
    return cv2.remap(image.astype(np.float32), maps[..., 0], maps[..., 1], cv2.INTER_LINEAR)


def test_homography_ground_truth_lands_on_the_same_content():
    rng = np.random.default_rng(3)
    for _ in range(5):
        pair = homography_pair(texture(400, 500), rng, 128, HomographyConfig())
        points0, points1 = pair.matches(step=3)
        assert len(points0) > 0.2 * (128 / 3) ** 2  # the overlap the sampler guarantees
        inner = ((points1 > 1) & (points1 < 126)).all(1)
        at0 = pair.image0[points0[inner, 1].astype(int), points0[inner, 0].astype(int)]
        at1 = bilinear(pair.image1, points1[inner]).reshape(-1, 3)
        error = np.abs(at0.astype(np.float32) - at1).mean()
        shuffled = np.abs(at0.astype(np.float32) - np.roll(at1, 7, axis=0)).mean()
        assert error < 2.0 and shuffled > 5 * error
        # the backward flow inverts the forward one
        back = pair.flow1[
            np.round(points1[inner, 1]).astype(int), np.round(points1[inner, 0]).astype(int)
        ]
        assert np.nanmedian(np.linalg.norm(back - points0[inner], axis=1)) < 0.8


def test_homography_sampling_respects_the_ranges():
    rng = np.random.default_rng(0)
    conf = HomographyConfig(rotation_deg=0, translation=0, skew=0, perspective=0, scale=(0.5, 2))
    size = 101
    centre = np.array([50.0, 50.0, 1.0])
    for _ in range(50):
        H = sample_homography(rng, size, conf)
        np.testing.assert_allclose(H @ centre, centre, atol=1e-9)  # only a zoom about the centre
        assert 0.5 - 1e-9 <= H[0, 0] <= 2 + 1e-9 and abs(H[0, 0] - H[1, 1]) < 1e-9
    full = HomographyConfig()
    angles = [
        np.degrees(np.arctan2(h[1, 0], h[0, 0]))
        for h in (sample_homography(rng, size, full) for _ in range(400))
    ]
    assert min(angles) < -150 and max(angles) > 150  # rotations cover +-180 degrees


def occluder_scene():
    """Camera 0 at the origin, camera 1 shifted 0.5 m right; a wall at z = 4 m and a
    square occluder (|x|, |y| < 0.3 m) at z = 2 m. Depth maps rendered by ray casting."""
    height, width = 48, 64
    K = np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])
    pose0, pose1 = np.eye(4), np.eye(4)
    pose1[0, 3] = 0.5

    def render(centre_x: float) -> np.ndarray:
        ys, xs = np.mgrid[0:height, 0:width]
        rays_x, rays_y = (xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1]
        hit_x, hit_y = centre_x + 2.0 * rays_x, 2.0 * rays_y  # where the ray meets z = 2
        occluded = (np.abs(hit_x) < 0.3) & (np.abs(hit_y) < 0.3)
        return np.where(occluded, 2.0, 4.0).astype(np.float32)

    return K, pose0, pose1, render(0.0), render(0.5)


def test_depth_warp_matches_projection_and_rejects_occluded_points():
    K, pose0, pose1, depth0, depth1 = occluder_scene()
    flow = depth_flow(depth0, K, pose0, depth1, K, pose1, DepthWarpConfig())
    ys, xs = np.mgrid[0 : depth0.shape[0], 0 : depth0.shape[1]]
    # independent geometry: the world point of each pixel and its image in camera 1
    world_x = (xs - K[0, 2]) / K[0, 0] * depth0
    world_y = (ys - K[1, 2]) / K[1, 1] * depth0
    expected_x = K[0, 0] * (world_x - 0.5) / depth0 + K[0, 2]
    expected_y = K[1, 1] * world_y / depth0 + K[1, 2]
    # a wall point is hidden from camera 1 when its ray to camera 1 crosses the occluder
    cross_x = 0.5 + (world_x - 0.5) * 2.0 / depth0
    cross_y = world_y * 2.0 / depth0
    hidden = (depth0 == 4.0) & (np.abs(cross_x) < 0.3) & (np.abs(cross_y) < 0.3)
    inside = (expected_x > 0.5) & (expected_x < 62.5) & (expected_y > 0.5) & (expected_y < 46.5)
    assert hidden.sum() > 50
    assert np.isnan(flow[hidden]).all()  # every occluded wall point is rejected
    kept = np.isfinite(flow[..., 0])
    visible = inside & ~hidden
    assert kept[visible].mean() > 0.95  # visible points survive (up to edge pixels)
    np.testing.assert_allclose(flow[kept][:, 0], expected_x[kept], atol=1e-3)
    np.testing.assert_allclose(flow[kept][:, 1], expected_y[kept], atol=1e-3)
    assert kept[depth0 == 2.0].mean() > 0.9  # the occluder itself is seen by both


def test_depth_warp_rejects_inconsistent_depth():
    K, pose0, pose1, depth0, depth1 = occluder_scene()
    wrong = depth1 * 1.1  # 10% depth error everywhere in frame 1
    flow = depth_flow(depth0, K, pose0, wrong, K, pose1, DepthWarpConfig())
    assert np.isnan(flow).all()
    loose = depth_flow(depth0, K, pose0, wrong, K, pose1, DepthWarpConfig(0.2, 1e9))
    assert np.isfinite(loose).any()


def test_depth_source_crops_keep_the_ground_truth():
    K, pose0, pose1, depth0, depth1 = occluder_scene()
    big = [cv2.resize(d, (128, 96), interpolation=cv2.INTER_NEAREST) for d in (depth0, depth1)]
    K2 = np.array([[100.0, 0, 63.5], [0, 100.0, 47.5], [0, 0, 1]])
    frames = [
        RGBDFrame(texture(96, 128, s), d, K2, p)
        for s, d, p in zip((0, 1), big, (pose0, pose1), strict=True)
    ]
    source = DepthSource([frames], size=64, max_gap=1, min_matches=10)
    pair = source.sample(np.random.default_rng(0))
    assert pair.image0.shape == (64, 64, 3) and pair.depth1.shape == (64, 64)
    points0, points1 = pair.matches()
    assert len(points0) > 100
    # a flow target's depth in crop 1 must agree with the depth of its origin seen from camera 1
    z1 = pair.depth1[np.round(points1[:, 1]).astype(int), np.round(points1[:, 0]).astype(int)]
    assert set(np.unique(z1)) <= {2.0, 4.0}


def test_video_flow_from_sparse_tracks():
    points = np.array([[10.2, 5.7], [3.0, 3.0], [40.0, 2.0]])
    targets = points + [5.0, -1.0]
    flow = points_flow(points, targets, (20, 30))
    assert np.isfinite(flow[..., 0]).sum() == 2  # the third point is outside
    np.testing.assert_allclose(flow[6, 10], [15.0, 5.0], atol=1e-5)  # moved with its pixel
    np.testing.assert_allclose(flow[3, 3], [8.0, 2.0])


def test_video_source_reads_the_tracks_layout(tmp_path):
    from pretrain.video_source import VideoSource

    base = texture(120, 160)
    shift = np.array([12.0, 7.0])
    frame1 = np.zeros_like(base)
    frame1[7:, 12:] = base[:-7, :-12]  # frame 1 = frame 0 moved by +shift
    for name, image in (("a.png", base), ("b.png", frame1)):
        cv2.imwrite(str(tmp_path / name), image[..., ::-1])
    rng = np.random.default_rng(1)
    kpts0 = rng.uniform([0, 0], [140, 110], (400, 2)).astype(np.float32)
    np.savez(
        tmp_path / "pairs.npz",
        frame_names=np.array(["a.png", "b.png"]),
        frame_indices=np.array([0, 1]),
        image_size=np.array([160, 120]),
        pairs=np.array([[0, 1]]),
        pair_offsets=np.array([0, 400]),
        kpts0=kpts0,
        kpts1=(kpts0 + shift).astype(np.float32),
        track_ids=np.arange(400),
    )
    source = VideoSource(tmp_path / "pairs.npz", tmp_path, size=96)
    for seed in range(4):
        pair = source.sample(np.random.default_rng(seed))
        points0, points1 = pair.matches()
        assert len(points0) > 50
        at0 = pair.image0[points0[:, 1].astype(int), points0[:, 0].astype(int)].astype(np.float32)
        at1 = bilinear(pair.image1, points1).reshape(-1, 3)
        assert np.abs(at0 - at1).mean() < 3.0


class _Constant:
    def __init__(self, name):
        self.name = name

    def sample(self, rng):
        return self.name


def test_mixture_draws_sources_in_proportion_to_their_weights():
    sources = {n: _Constant(n) for n in ("a", "b", "c")}
    sampler = MixtureSampler(sources, {"a": 3.0, "b": 1.0, "c": 0.0})
    rng = np.random.default_rng(0)
    draws = [sampler.sample(rng) for _ in range(4000)]
    share_a = draws.count("a") / len(draws)
    assert abs(share_a - 0.75) < 0.03 and "c" not in draws
    with pytest.raises(ValueError, match="unknown"):
        MixtureSampler(sources, {"d": 1.0})
    with pytest.raises(ValueError, match="positive"):
        MixtureSampler(sources, {"a": 0.0})


def test_stimuli_are_pixel_aligned_and_pluggable():
    image = np.zeros((64, 64, 3), np.uint8)
    image[:, 32:] = 200  # a vertical step edge at x = 32
    depth = np.full((64, 64), 2.0, np.float32)
    depth[:, 32:] = 4.0
    rng = np.random.default_rng(0)
    for name, generator in GENERATORS.items():
        out = generator(image, depth, rng)
        assert out.shape == image.shape and out.dtype == np.uint8, name
        grey = out.astype(np.float32).mean(2)
        if name in ("edges", "depth", "remap", "map", "night"):
            # the structure stays where it was: the step's column differs most
            profile = np.abs(np.diff(grey.mean(0)))
            assert abs(int(profile.argmax()) - 31) <= 2, name
    # radar: smooth surfaces dark, the edge bright, under multiplicative speckle
    sar = GENERATORS["speckle"](image, depth, rng).astype(np.float32).mean(2)
    edge = sar[:, 30:34].mean()
    assert edge > 3 * sar[:, :24].mean() and edge > 1.1 * sar[:, 40:].mean()
    assert sar[:, 40:].std() > 5  # speckle, not a flat rendering
    # pseudo-colour: a colour per side of the edge, changing only near it
    colour = GENERATORS["pseudocolour"](image, depth, rng).astype(np.float32)
    assert colour[:, :16].std(axis=(0, 1)).max() < 1 and colour[:, 48:].std(axis=(0, 1)).max() < 1
    assert np.abs(colour[:, :16].mean((0, 1)) - colour[:, 48:].mean((0, 1))).max() > 30
    assert GENERATORS["depth"](image, None, rng) is None
    assert resolve("pretrain.stimulus:edges") is GENERATORS["edges"]
    with pytest.raises(ValueError):
        resolve("cyclegan")
    pair = TrainPair(image, image, np.zeros((64, 64, 2)), np.zeros((64, 64, 2)), "x", depth)
    changed, applied = Stimulus(1.0, {"edges": 1.0})(pair, rng)
    assert applied == "edges" and not np.array_equal(changed.image1, image)
    assert changed.flow0 is pair.flow0  # ground truth untouched
    same, applied = Stimulus(0.0, {"edges": 1.0})(pair, rng)
    assert same is pair and applied == "none"


def _shift_flow(size: int, dx: float, dy: float) -> np.ndarray:
    ys, xs = np.mgrid[0:size, 0:size]
    flow = np.stack([xs + dx, ys + dy], -1).astype(np.float32)
    outside = (flow < -0.5) | (flow >= size - 0.5)
    flow[outside.any(-1)] = np.nan
    return flow


def test_coarse_and_fine_supervision_of_a_shift():
    size, step = 64, 8
    flow0, flow1 = _shift_flow(size, 8, 3), _shift_flow(size, -8, -3)
    found = coarse_matches(flow0, flow1, step)
    width = size // step
    # cell (row r, col c) -> (r, c + 1) (a 3 px vertical shift keeps the centre in its row)
    assert len(found) == width * (width - 1)
    np.testing.assert_array_equal(found[:, 1], found[:, 0] + 1)
    import torch

    flows = torch.from_numpy(flow0)[None]
    i, j = torch.from_numpy(found[:, 0]), torch.from_numpy(found[:, 1])
    targets = fine_targets(flows, torch.zeros_like(i), i, j, width, step)
    # pixel (row y, col x) of the window lands at (y + 3, x) of the target window
    expected = np.full(64, -1)
    for y in range(step - 3):
        for x in range(step):
            expected[y * step + x] = (y + 3) * step + x
    np.testing.assert_array_equal(targets[0].numpy(), expected)
