"""Inputs of the 3D view: frames, intrinsics, KITTI calibration and poses, and the scene of
a tracked sequence."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from matchers.prepare import IMAGE_SUFFIXES
from matchers.reconstruction import (
    Camera,
    Scene,
    chained_poses,
    track_scene,
    world_to_camera,
)
from matchers.types import Matches

from .tracks import TrackResult


def frames_in(folder: Path) -> list[Path]:
    """Image files of a folder (or its image_l/ subfolder, KITTI's layout), sorted by name."""
    if (folder / "image_l").is_dir():
        folder = folder / "image_l"
    frames = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if len(frames) < 2:
        raise ValueError(f"{folder} holds fewer than two frames")
    return frames


def kitti_intrinsics(calib: Path) -> np.ndarray:
    """K of the left grey camera: the first row (P0) of KITTI's calib.txt."""
    first = calib.read_text().split("\n")[0].split()
    values = [float(v) for v in first if not v.endswith(":")]
    return np.array(values[:12]).reshape(3, 4)[:, :3]


def kitti_poses(poses: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """World-to-camera (R, t) per frame from KITTI's poses.txt (camera-to-world rows)."""
    return [world_to_camera(row.reshape(3, 4)) for row in np.loadtxt(poses).reshape(-1, 12)]


def sequence_scene(result: TrackResult, K: np.ndarray, poses: list | None = None) -> Scene:
    """Cameras of a tracked sequence and its tracks triangulated from all their views; with
    ``poses`` (world-to-camera per kept frame) in their frame, else with poses chained
    from consecutive frames' matches (unit steps)."""
    images = list(result.frames.images)
    if poses is None:
        consecutive = [result.raw.get((i, i + 1), Matches.empty()) for i in range(len(images) - 1)]
        poses = chained_poses(images, consecutive, K)
    cameras = tuple(
        Camera(np.asarray(K, float), R, t, image, name)
        for (R, t), image, name in zip(poses, images, result.frames.names, strict=True)
    )
    tracks = result.tracks
    return track_scene(cameras, tracks.track_ids, tracks.frames, tracks.points)
