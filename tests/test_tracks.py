"""Video pseudo ground truth: each stage on hand-made input, then real sequences with GT."""

import json
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import textured_image

from app.tracks_rerun import write_recording
from matchers import create_matcher
from matchers.imageio import ImageLoadError
from matchers.types import Matches
from pretrain.accuracy import epipolar_errors, flow_errors, read_trajectory_log
from pretrain.jobs import TrackJob, run_jobs
from pretrain.output import read_pairs, write_outputs
from pretrain.refine import refine_tracks
from pretrain.scene_inputs import kitti_intrinsics, kitti_poses
from pretrain.tracks import (
    TrackConfig,
    Tracks,
    build_tracks,
    coverage_sample,
    link_tracks,
    merge_points,
    non_maximum_merge,
    select_pairs,
)
from pretrain.video import Frames, read_frames


def test_nms_keeps_the_most_confident_point_per_window():
    points = np.array([[10.0, 10.0], [12.0, 11.0], [30.0, 30.0], [13.5, 10.0]])
    merged = non_maximum_merge(points, np.array([0.5, 0.9, 0.7, 0.4]), window=7)
    np.testing.assert_array_equal(merged.points, [[12.0, 11.0], [30.0, 30.0]])
    np.testing.assert_array_equal(merged.assignment, [0, 0, 1, 0])
    gim = non_maximum_merge(points, np.array([0.5, 0.9, 0.7, 0.4]), window=1)
    assert len(gim.points) == 4  # nothing within 1 px


def test_tracks_never_visit_a_frame_twice():
    # Frame 0 points A, B both match frame 1 point C: only the more confident link survives.
    raw = {
        (0, 1): Matches([[10, 10], [50, 50]], [[20, 20], [20, 20]], [0.9, 0.5]),
        (1, 2): Matches([[20, 20]], [[30, 30]], [0.8]),
    }
    merged, links = merge_points(raw, 3, window=1)
    tracks = link_tracks(merged, links, {p: m.confidence for p, m in raw.items()})
    assert tracks.rejected == 1
    for track in range(tracks.count):
        frames = tracks.frames[tracks.track_ids == track]
        assert len(frames) == len(set(frames))
    (long_track,) = [t for t in range(tracks.count) if (tracks.track_ids == t).sum() == 3]
    np.testing.assert_array_equal(
        tracks.points[tracks.track_ids == long_track], [[10, 10], [20, 20], [30, 30]]
    )


def test_refinement_recovers_a_known_subpixel_shift():
    image = cv2.GaussianBlur(textured_image(120, 160, seed=4), (5, 5), 1.5)
    shift = np.array([0.6, -0.4])
    moved = cv2.warpAffine(
        image, np.array([[1, 0, shift[0]], [0, 1, shift[1]]]), (160, 120), flags=cv2.INTER_CUBIC
    )
    frames = Frames((image, moved), (0, 1), ("a", "b"))
    grid = np.stack(np.meshgrid(np.arange(30, 140, 20.0), np.arange(30, 100, 20.0)), -1).reshape(
        -1, 2
    )
    count = len(grid)
    # Both views start at the same pixel: the true displacement (0.72 px) is missing.
    tracks = Tracks(
        np.repeat(np.arange(count), 2),
        np.tile([0, 1], count),
        np.repeat(grid, 2, axis=0),
        np.tile([0.9, 0.5], count),
        np.zeros((2 * count, 2)),
    )
    refined = refine_tracks(tracks, frames, TrackConfig())
    displacement = refined.points[1::2] - refined.points[0::2]  # whichever view was the reference
    error = np.linalg.norm(displacement - shift, axis=1)
    assert np.median(error) < 0.15 and np.percentile(error, 90) < 0.4
    moved_views = np.abs(refined.offsets).sum(axis=1) > 0
    assert (moved_views.reshape(-1, 2).sum(axis=1) <= 1).all()  # one reference per track stays


def test_dense_matches_are_sampled_for_confidence_and_coverage():
    height, width = 20, 30
    certainty = np.full((height, width), 0.05, np.float32)
    certainty[3, 5], certainty[12, 17], certainty[19, 29] = 0.9, 0.6, 0.7  # one peak per cell
    grid_x, grid_y = np.meshgrid(
        np.arange(width, dtype=np.float32), np.arange(height, dtype=np.float32)
    )
    warp = np.dstack([grid_x + 2.0, grid_y - 1.0])  # image 1 = image 0 shifted by (2, -1)
    dense = Matches(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), warp=warp, certainty=certainty)
    sampled = coverage_sample(dense, cell=8, min_certainty=0.1)
    order = np.argsort(sampled.kpts0[:, 0])
    np.testing.assert_array_equal(sampled.kpts0[order], [[5, 3], [17, 12], [29, 19]])
    np.testing.assert_allclose(sampled.kpts1[order], [[7, 2], [19, 11], [31, 18]])
    np.testing.assert_allclose(np.sort(sampled.confidence), [0.6, 0.7, 0.9])
    sparse = Matches([[1.0, 2.0]], [[3.0, 4.0]], [0.5])
    assert coverage_sample(sparse, 8, 0.1) is sparse


def test_pair_selection_thresholds():
    count = 50
    ids = np.repeat(np.arange(count), 2)
    frames_of = np.tile([0, 1], count)
    rng = np.random.default_rng(0)
    start = rng.uniform(0, 400, (count, 2))
    points = np.stack([start, start + [40.0, 0.0]], 1).reshape(-1, 2)
    tracks = Tracks(ids, frames_of, points, np.ones(2 * count), np.zeros((2 * count, 2)))
    frames = Frames((np.zeros((10, 10, 3), np.uint8),) * 2, (0, 30), ("a", "b"))
    config = TrackConfig(min_covisible=40, min_motion=30.0, min_frame_gap=20)
    (pair,) = select_pairs(tracks, frames, config)
    assert pair.covisible == 50 and pair.mean_motion == pytest.approx(40.0)
    assert select_pairs(tracks, frames, TrackConfig(min_covisible=60)) == []
    assert select_pairs(tracks, frames, TrackConfig(min_covisible=40, min_motion=50)) == []
    assert (
        select_pairs(
            tracks, Frames(frames.images, (0, 10), ("a", "b")), TrackConfig(min_covisible=40)
        )
        == []
    )


def synthetic_video(folder: Path, count: int = 6) -> list[np.ndarray]:
    base = textured_image(240, 320, seed=8)
    images = [np.roll(base, 6 * i, axis=1) for i in range(count)]
    for i, image in enumerate(images):
        cv2.imwrite(str(folder / f"{i:03d}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return images


def test_reads_folders_zips_and_videos_and_refuses_others(tmp_path):
    images = synthetic_video(tmp_path)
    assert read_frames(tmp_path, interval=2).indices == (0, 2, 4)
    archive = tmp_path / "frames.zip"
    with zipfile.ZipFile(archive, "w") as handle:
        for path in sorted(tmp_path.glob("*.png")):
            handle.write(path, path.name)
    assert len(read_frames(archive, interval=1, max_frames=4)) == 4
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (320, 240))
    for image in images:
        writer.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    writer.release()
    assert read_frames(video, interval=3).indices == (0, 3)
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    with pytest.raises(ImageLoadError):
        read_frames(text)


def test_pipeline_outputs_and_recording(tmp_path):
    synthetic_video(tmp_path)
    config = TrackConfig(next_frames=3, min_frame_gap=2, min_covisible=30, min_motion=10)
    job = TrackJob(
        tmp_path,
        tmp_path / "out",
        "sift",
        {"max_keypoints": 1000},
        config,
        interval=1,
        recorder=write_recording,
    )
    _, summary = job.run()
    assert "tracks" in summary
    stats = json.loads((tmp_path / "out/stats.json").read_text())
    assert stats["tracks"] > 100 and stats["selected_pairs"] >= 1
    pairs = read_pairs(tmp_path / "out/pairs.npz")
    assert len(pairs) == stats["selected_pairs"]
    for pair in pairs:  # a pure horizontal roll of 6 px per frame
        frame0, frame1 = pair["frames"]
        motion = pair["kpts1"] - pair["kpts0"]
        assert np.median(motion[:, 0]) == pytest.approx(6 * (frame1 - frame0), abs=0.5)
    import rerun.chunk

    entities = {
        chunk.entity_path for chunk in rerun.chunk.RrdReader(tmp_path / "out/tracks.rrd").stream()
    }
    for expected in (
        "/frames/image",
        "/frames/image/raw",
        "/frames/image/merged",
        "/frames/image/tracks",
        "/frames/image/refinement",
        "/raw_pairs/canvas/lines",
        "/selected/canvas/lines",
        "/stats/summary",
        "/stats/tracks_in_frame",
    ):
        assert expected in entities, expected


def two_sequence_jobs(tmp_path):
    config = TrackConfig(next_frames=2, min_covisible=10, min_frame_gap=0, min_motion=1)
    jobs = []
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        synthetic_video(tmp_path / name, 4)
        jobs.append(
            TrackJob(tmp_path / name, tmp_path / "out" / name, "orb", {}, config, interval=1)
        )
    return jobs


@pytest.mark.parametrize("ray_address", [None, "local"], ids=["process pool", "local Ray"])
def test_sequences_run_independently_in_parallel(tmp_path, ray_address):
    summaries = sorted(run_jobs(two_sequence_jobs(tmp_path), workers=2, ray_address=ray_address))
    assert [s.split(":")[0] for s in summaries] == ["a", "b"]
    for name in ("a", "b"):
        stats = json.loads((tmp_path / "out" / name / "stats.json").read_text())
        assert stats["frames"] == 4 and (tmp_path / "out" / name / "pairs.npz").exists()


@pytest.mark.data
def test_kitti_pseudo_ground_truth_is_epipolar_consistent(data_dir):
    folder = data_dir / "video/kitti_seq1"
    frames = read_frames(folder, interval=2, max_frames=16)
    K = kitti_intrinsics(folder / "calib.txt")
    poses = [kitti_poses(folder / "poses.txt")[i] for i in frames.indices]
    config = TrackConfig(next_frames=5, min_frame_gap=10, min_covisible=100)
    result = build_tracks(frames, create_matcher("sift"), config)
    assert result.pairs, "no pair selected"
    near = [(a, b) for a in range(len(frames)) for b in range(a + 1, min(a + 6, len(frames)))]
    before = epipolar_errors(result.tracks, near, K, poses, refined=False)
    after = epipolar_errors(result.tracks, near, K, poses, refined=True)
    selected = epipolar_errors(result.tracks, result.pairs, K, poses)
    print(
        f"KITTI epipolar error of track correspondences (median px): before refinement "
        f"{np.median(before):.3f}, after {np.median(after):.3f}; selected pairs' matches "
        f"{np.median(selected):.3f} (p90 {np.percentile(selected, 90):.2f}), "
        f"{len(result.pairs)} pairs"
    )
    assert np.median(after) <= np.median(before) * 1.01
    assert np.median(selected) < 2.0


@pytest.mark.data
def test_rgbd_tracks_follow_the_true_flow(data_dir):
    folder = data_dir / "video/open3d_rgbd/RGBD"
    frames = read_frames(folder / "color", interval=1)
    K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])
    poses = read_trajectory_log(folder / "trajectory.log")
    depths = [
        cv2.imread(str(folder / "depth" / f"{i:05d}.png"), cv2.IMREAD_UNCHANGED) / 1000.0
        for i in range(len(frames))
    ]
    result = build_tracks(
        frames, create_matcher("sift"), TrackConfig(next_frames=4, min_frame_gap=0)
    )
    pairs = [(a, b) for a in range(len(frames)) for b in range(a + 1, len(frames))]
    before = flow_errors(result.tracks, pairs, K, poses, depths, refined=False)
    after = flow_errors(result.tracks, pairs, K, poses, depths, refined=True)
    print(
        f"RGB-D flow error (median px): before refinement {np.median(before):.3f}, after "
        f"{np.median(after):.3f}; p90 {np.percentile(before, 90):.2f} -> "
        f"{np.percentile(after, 90):.2f}"
    )
    assert np.median(after) < 0.5 and np.median(after) < np.median(before)


def test_write_outputs_layout(tmp_path):
    frames = Frames((np.zeros((8, 10, 3), np.uint8),) * 2, (0, 25), ("a.png", "b.png"))
    empty_tracks = Tracks(
        np.zeros(0, int), np.zeros(0, int), np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2))
    )
    from pretrain.tracks import TrackResult

    result = TrackResult(frames, TrackConfig(), {}, [], empty_tracks, [])
    npz, stats = write_outputs(result, tmp_path)
    data = np.load(npz)
    assert list(data["image_size"]) == [10, 8] and data["pairs"].shape == (0, 2)
    assert list(data["pair_offsets"]) == [0] and read_pairs(npz) == []
    assert json.loads(stats.read_text())["frames"] == 2
