"""CPU benchmark of the video pseudo ground-truth pipeline on KITTI (kitti_seq1).

Prints frames per second of the whole pipeline with the default matcher (and the time
of each stage), and, on the same matches, the two merge strategies: the paper's 7x7
non-maximum merge and GIM-style merging within 1 px (ablation 9): track count, length
distribution, pairs selected, and the pairs' epipolar error against the GT poses.

    python bench/tracks_cpu.py [--interval 2] [--frames 26] [--next-frames 5] [--threads 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import torch

from matchers.registry import DEFAULT_MATCHER, create_matcher
from pretrain.accuracy import epipolar_errors
from pretrain.refine import refine_tracks
from pretrain.scene_inputs import kitti_intrinsics, kitti_poses
from pretrain.tracks import (
    TrackConfig,
    link_tracks,
    match_windows,
    merge_points,
    select_pairs,
    verify_pairs,
)
from pretrain.video import read_frames

KITTI = Path(__file__).resolve().parents[2] / "shared" / "data" / "video" / "kitti_seq1"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--interval", type=int, default=2)
    parser.add_argument("--frames", type=int, default=26)
    parser.add_argument("--next-frames", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    frames = read_frames(KITTI, args.interval, args.frames)
    K = kitti_intrinsics(KITTI / "calib.txt")
    poses = [kitti_poses(KITTI / "poses.txt")[i] for i in frames.indices]
    config = TrackConfig(next_frames=args.next_frames, min_frame_gap=10, min_covisible=100)
    start = time.perf_counter()
    raw = match_windows(frames, create_matcher(DEFAULT_MATCHER), config.next_frames)
    raw = verify_pairs(raw, config.pair_ransac_threshold)
    match_seconds = time.perf_counter() - start
    print(
        f"kitti_seq1: {len(frames)} frames (every {args.interval}th), {frames.images[0].shape[1]}x"
        f"{frames.images[0].shape[0]}, {len(raw)} pairs (next {args.next_frames}), matcher "
        f"{DEFAULT_MATCHER}, {args.threads} threads\n"
    )
    print(
        f"{'merge':22s} {'merge s':>8s} {'refine s':>9s} {'total s':>8s} {'fps':>6s} "
        f"{'tracks':>7s} {'mean len':>9s} {'len>=5':>7s} {'max len':>8s} {'pairs':>6s} "
        f"{'pair epi px':>12s}"
    )
    for name, window in (("paper NMS 7x7", 7), ("GIM-style 1 px", 1)):
        variant = dataclasses.replace(config, merge_window=window)
        begin = time.perf_counter()
        merged, links = merge_points(raw, len(frames), window)
        tracks = link_tracks(merged, links, {p: m.confidence for p, m in raw.items()})
        merge_seconds = time.perf_counter() - begin
        begin = time.perf_counter()
        tracks = refine_tracks(tracks, frames, variant)
        refine_seconds = time.perf_counter() - begin
        pairs = select_pairs(tracks, frames, variant)
        total = match_seconds + merge_seconds + refine_seconds
        lengths = tracks.lengths()
        error = epipolar_errors(tracks, pairs, K, poses)
        print(
            f"{name:22s} {merge_seconds:8.2f} {refine_seconds:9.2f} {total:8.2f} "
            f"{len(frames) / total:6.2f} {tracks.count:7d} {lengths.mean():9.2f} "
            f"{int((lengths >= 5).sum()):7d} {int(lengths.max()):8d} {len(pairs):6d} "
            f"{np.median(error) if len(error) else float('nan'):12.2f}"
        )
    print(
        f"\nmatching (shared by both rows): {match_seconds:.2f} s = "
        f"{len(frames) / match_seconds:.2f} frames/s"
    )


if __name__ == "__main__":
    main()
