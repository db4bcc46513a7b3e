"""Data source (ii): multi-view RGB-D frames; ground truth by depth warping.

A pixel p_i of frame i with depth D_i(p_i) is lifted, moved by the relative pose and
projected into frame j: p_j with depth z_j. It is kept only when (paper, eq. 1-2)
  e_d = |D_j(p_j) - z_j| / z_j < 0.05     (the warped depth agrees: not occluded)
  e_c = |p_i - warp_ji(p_j)| < 3 px       (the cycle back through D_j returns to p_i)
Poses are camera-to-world 4x4; depth in metres, 0 = unknown; K is 3x3 in pixels with
(0, 0) the centre of the top-left pixel.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from matchers.imageio import load_image

from .homography import pixel_grid
from .pair import TrainPair, inside


@dataclass(frozen=True)
class DepthWarpConfig:
    """Thresholds of the depth-warp filter."""

    max_depth_error: float = 0.05  # e_d: relative error of the warped depth
    max_cycle_px: float = 3.0  # e_c: cycle projection error in pixels


def project(points: np.ndarray, depth: np.ndarray, K0, pose0, K1, pose1):
    """Pixels (..., 2) of camera 0 at ``depth`` (...) -> pixels (..., 2) in camera 1 and
    their depth z1 (...)."""
    homogeneous = np.concatenate([points, np.ones_like(points[..., :1])], -1)
    rays = homogeneous @ np.linalg.inv(K0).T
    camera0 = rays * depth[..., None]
    relative = np.linalg.inv(pose1) @ pose0
    camera1 = camera0 @ relative[:3, :3].T + relative[:3, 3]
    z1 = camera1[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        pixels = (camera1 @ K1.T)[..., :2] / z1[..., None]
    return pixels, z1


def lookup(depth: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Depth at the nearest pixel of each (x, y); 0 outside the image or non-finite."""
    height, width = depth.shape
    finite = np.isfinite(pixels).all(-1)
    index = np.where(finite[..., None], np.round(pixels), -1).astype(np.int64)
    inside = (index[..., 0] >= 0) & (index[..., 0] < width) & (index[..., 1] >= 0)
    inside &= index[..., 1] < height
    values = np.zeros(pixels.shape[:-1], depth.dtype)
    values[inside] = depth[index[..., 1][inside], index[..., 0][inside]]
    return values


def depth_flow(depth0, K0, pose0, depth1, K1, pose1, conf: DepthWarpConfig) -> np.ndarray:
    """(H0, W0, 2) image-1 position of every image-0 pixel that passes both checks, NaN
    elsewhere (no depth, outside, occluded, inconsistent)."""
    grid = pixel_grid(*depth0.shape)
    pixels1, z1 = project(grid, depth0, K0, pose0, K1, pose1)
    observed = lookup(depth1, pixels1)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth_error = np.abs(observed - z1) / z1
    back, _ = project(pixels1, observed, K1, pose1, K0, pose0)
    cycle = np.linalg.norm(back - grid, axis=-1)
    keep = (depth0 > 0) & (observed > 0) & (z1 > 0)
    keep &= (depth_error < conf.max_depth_error) & (cycle < conf.max_cycle_px)
    flow = np.where(keep[..., None], pixels1, np.nan)
    return flow.astype(np.float32)


@dataclass(frozen=True, eq=False)
class RGBDFrame:
    image: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres, 0 unknown
    K: np.ndarray  # 3x3
    pose: np.ndarray  # 4x4 camera-to-world


def _quaternion_pose(values) -> np.ndarray:
    tx, ty, tz, qx, qy, qz, qw = values
    rotation = np.array(
        [
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
            [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
            [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)],
        ]
    )
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation, (tx, ty, tz)
    return pose


def read_scene(folder: Path, layout: str, depth_scale: float, K=None) -> list[RGBDFrame]:
    """Frames of one scene in the layouts of ``shared/data/train/rgbd`` (see its README).

    layout "named": images/*.png, depth/*.png, poses.txt (name + 16 values), K.txt.
    layout "tum": color/N.png, depth/N.(pgm|png), pose.txt (tx ty tz qx qy qz qw per
    frame N = line number), K given as (fx, fy, cx, cy).
    ``depth_scale`` converts stored depth to metres.
    """
    frames = []
    if layout == "named":
        matrix = np.loadtxt(folder / "K.txt")
        for line in (folder / "poses.txt").read_text().split("\n"):
            if not line.strip():
                continue
            name, *values = line.split()
            depth = cv2.imread(str(folder / "depth" / name), cv2.IMREAD_UNCHANGED)
            pose = np.array(values, float).reshape(4, 4)
            image = load_image(folder / "images" / name).rgb
            frames.append(RGBDFrame(image, depth.astype(np.float32) * depth_scale, matrix, pose))
    elif layout == "tum":
        fx, fy, cx, cy = K
        matrix = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], float)
        rows = np.loadtxt(folder / "pose.txt", ndmin=2)
        for number, values in enumerate(rows, start=1):
            depth_path = next((folder / "depth").glob(f"{number}.*"))
            depth = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED).astype(np.float32)
            image = load_image(folder / "color" / f"{number}.png").rgb
            frames.append(RGBDFrame(image, depth * depth_scale, matrix, _quaternion_pose(values)))
    else:
        raise ValueError(f"unknown RGB-D layout {layout!r}; use 'named' or 'tum'")
    return frames


def _scaled(frame: RGBDFrame, factor: float) -> RGBDFrame:
    """The frame resized by ``factor`` (depth by nearest neighbour), K to match."""
    height, width = frame.depth.shape
    size = (round(width * factor), round(height * factor))
    image = cv2.resize(frame.image, size, interpolation=cv2.INTER_AREA)
    depth = cv2.resize(frame.depth, size, interpolation=cv2.INTER_NEAREST)
    sx, sy = size[0] / width, size[1] / height
    to_new = np.array([[sx, 0, (sx - 1) / 2], [0, sy, (sy - 1) / 2], [0, 0, 1]])
    return RGBDFrame(image, depth, to_new @ frame.K, frame.pose)


class DepthSource:
    """Pairs of frames at most ``max_gap`` apart within a scene, scaled so the shorter side
    is the crop size, cropped (each frame independently, towards its overlap), with
    depth-warp flows both ways. Pairs with fewer than ``min_matches`` valid pixels are
    redrawn."""

    name = "depth"

    def __init__(
        self,
        scenes: list[list[RGBDFrame]],
        size: int,
        max_gap: int = 2,
        conf: DepthWarpConfig | None = None,
        min_matches: int = 2000,
    ):
        self.size, self.max_gap, self.min_matches = size, max_gap, min_matches
        self.conf = conf or DepthWarpConfig()
        self.scenes = [
            [_scaled(f, size / min(f.depth.shape)) for f in frames]
            for frames in scenes
            if len(frames) > 1
        ]
        if not self.scenes:
            raise ValueError("the depth source needs a scene with at least two frames")

    def sample(self, rng: np.random.Generator) -> TrainPair:
        for _ in range(50):
            frames = self.scenes[rng.integers(len(self.scenes))]
            i = int(rng.integers(len(frames)))
            j = i + int(rng.choice([-1, 1])) * int(rng.integers(1, self.max_gap + 1))
            if not 0 <= j < len(frames):
                continue
            pair = self._crop(frames[i], frames[j], rng)
            if np.isfinite(pair.flow0[..., 0]).sum() >= self.min_matches:
                return pair
        return pair

    def _crop(self, frame0: RGBDFrame, frame1: RGBDFrame, rng) -> TrainPair:
        flow0 = depth_flow(
            frame0.depth, frame0.K, frame0.pose, frame1.depth, frame1.K, frame1.pose, self.conf
        )
        flow1 = depth_flow(
            frame1.depth, frame1.K, frame1.pose, frame0.depth, frame0.K, frame0.pose, self.conf
        )
        size = self.size
        o0 = _offset(frame0.depth.shape, size, rng)
        valid = np.isfinite(flow0[o0[1] : o0[1] + size, o0[0] : o0[0] + size, 0])
        if valid.any():  # centre image 1's crop on where image 0's crop lands
            centre = np.nanmedian(flow0[o0[1] : o0[1] + size, o0[0] : o0[0] + size], (0, 1))
            o1 = _clamped(centre - size / 2, frame1.depth.shape, size)
        else:
            o1 = _offset(frame1.depth.shape, size, rng)
        crop0 = (slice(o0[1], o0[1] + size), slice(o0[0], o0[0] + size))
        crop1 = (slice(o1[1], o1[1] + size), slice(o1[0], o1[0] + size))
        flow0 = _crop_flow(flow0[crop0], o1, size)
        flow1 = _crop_flow(flow1[crop1], o0, size)
        return TrainPair(
            np.ascontiguousarray(frame0.image[crop0]),
            np.ascontiguousarray(frame1.image[crop1]),
            flow0,
            flow1,
            "depth",
            depth1=np.ascontiguousarray(frame1.depth[crop1]),
        )


def _offset(shape, size, rng) -> tuple[int, int]:
    return int(rng.integers(0, shape[1] - size + 1)), int(rng.integers(0, shape[0] - size + 1))


def _clamped(corner: np.ndarray, shape, size) -> tuple[int, int]:
    x = int(np.clip(round(float(corner[0])), 0, shape[1] - size))
    y = int(np.clip(round(float(corner[1])), 0, shape[0] - size))
    return x, y


def _crop_flow(flow: np.ndarray, target_offset: tuple[int, int], size: int) -> np.ndarray:
    """Flow into a crop of the other frame starting at ``target_offset``; NaN outside."""
    shifted = flow - np.array(target_offset, np.float32)
    return inside(shifted, (size, size))
