"""How right the pseudo ground truth is, against real ground truth.

``epipolar_errors``: symmetric epipolar distance of track correspondences under the
fundamental matrix of known poses (KITTI). ``flow_errors``: distance to the true
position given depth and poses (an RGB-D sequence). Both are measured for the
positions before and after refinement.
"""

from __future__ import annotations

import numpy as np

from matchers.geometry import symmetric_epipolar_distance
from matchers.reconstruction import relative_from_world, world_to_camera

from .tracks import Tracks


def fundamental_from_poses(K: np.ndarray, pose0, pose1) -> np.ndarray:
    """F with x1^T F x0 = 0 from world-to-camera poses (R, t) sharing intrinsics K."""
    R, t = relative_from_world(*pose0, *pose1)
    skew = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    inverse = np.linalg.inv(K)
    return inverse.T @ skew @ R @ inverse


def correspondences(
    tracks: Tracks,
    frame0: int,
    frame1: int,
    refined: bool = True,
    track_ids: np.ndarray | None = None,
):
    """(points in frame0, points in frame1) of the tracks seen in both (only ``track_ids``
    when given, e.g. a selected pair's verified matches)."""
    points = tracks.points if refined else tracks.points - tracks.offsets
    ids0 = tracks.track_ids[tracks.frames == frame0]
    ids1 = tracks.track_ids[tracks.frames == frame1]
    common = np.intersect1d(ids0, ids1)
    if track_ids is not None:
        common = np.intersect1d(common, track_ids)
    lookup0 = dict(zip(ids0, points[tracks.frames == frame0], strict=True))
    lookup1 = dict(zip(ids1, points[tracks.frames == frame1], strict=True))
    return (
        np.array([lookup0[t] for t in common]).reshape(-1, 2),
        np.array([lookup1[t] for t in common]).reshape(-1, 2),
    )


def _pair_spec(pair) -> tuple[int, int, np.ndarray | None]:
    if isinstance(pair, tuple):
        return pair[0], pair[1], None
    return pair.frame0, pair.frame1, pair.track_ids


def epipolar_errors(
    tracks: Tracks, pairs: list, K: np.ndarray, poses: list, refined: bool = True
) -> np.ndarray:
    """All symmetric epipolar distances (pixels) of the given pairs: (frame0, frame1) for
    every co-visible track, or ``SelectedPair``s for their verified matches only."""
    errors = []
    for pair in pairs:
        frame0, frame1, ids = _pair_spec(pair)
        x0, x1 = correspondences(tracks, frame0, frame1, refined, ids)
        if len(x0):
            F = fundamental_from_poses(K, poses[frame0], poses[frame1])
            errors.append(symmetric_epipolar_distance(x0, x1, F))
    return np.concatenate(errors) if errors else np.zeros(0)


def flow_errors(
    tracks: Tracks,
    pairs: list[tuple[int, int]],
    K: np.ndarray,
    poses: list,
    depths: list[np.ndarray],
    refined: bool = True,
) -> np.ndarray:
    """Distances (pixels) between tracked positions in frame1 and where frame0's points
    truly go, from frame0's depth (metres; 0 = unknown, skipped) and the poses."""
    errors = []
    inverse = np.linalg.inv(K)
    for frame0, frame1 in pairs:
        x0, x1 = correspondences(tracks, frame0, frame1, refined)
        if not len(x0):
            continue
        rows = np.clip(np.round(x0[:, 1]).astype(int), 0, depths[frame0].shape[0] - 1)
        cols = np.clip(np.round(x0[:, 0]).astype(int), 0, depths[frame0].shape[1] - 1)
        z = depths[frame0][rows, cols]
        valid = z > 0
        rays = np.hstack([x0[valid], np.ones((valid.sum(), 1))]) @ inverse.T
        camera0 = rays * z[valid, None]
        R, t = relative_from_world(*poses[frame0], *poses[frame1])
        camera1 = camera0 @ R.T + t
        projected = camera1 @ K.T
        truth = projected[:, :2] / projected[:, 2:]
        errors.append(np.linalg.norm(truth - x1[valid], axis=1))
    return np.concatenate(errors) if errors else np.zeros(0)


def read_trajectory_log(path) -> list[tuple[np.ndarray, np.ndarray]]:
    """World-to-camera (R, t) per frame from an Open3D/Redwood trajectory.log (a line of
    indices, then the 4x4 camera-to-world matrix, per frame)."""
    rows = [line.split() for line in open(path) if line.strip()]
    return [world_to_camera(np.array(rows[i + 1 : i + 5], float)) for i in range(0, len(rows), 5)]
