"""Two-view and multi-view 3D from matches: intrinsics, relative pose, triangulation.

Cameras follow OpenCV: x = K [R | t] X, camera z forward, X_cam = R X_world + t.
A pose given camera-to-world (KITTI's poses.txt) is inverted in ``world_to_camera``.
Pure numpy/OpenCV; the viser view lives in ``app/viewers.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .geometry import EstimatorOptions, relative_pose
from .imageio import LoadedImage
from .types import Matches

DEFAULT_FOV_DEG = 60.0  # assumed horizontal field of view when nothing better is known
MIN_PARALLAX_DEG = 1.0  # points seen under a smaller angle are too uncertain to keep


def intrinsics_from_fov(width: int, height: int, fov_deg: float = DEFAULT_FOV_DEG) -> np.ndarray:
    """K with the principal point at the image centre and the given horizontal FOV."""
    focal = (width / 2) / np.tan(np.radians(fov_deg) / 2)
    return np.array([[focal, 0, (width - 1) / 2], [0, focal, (height - 1) / 2], [0, 0, 1]])


def intrinsics_from_focal_35mm(width: int, height: int, focal_35mm: float) -> np.ndarray:
    """K from EXIF FocalLengthIn35mmFilm: the 35 mm frame's 43.27 mm diagonal spans the
    image diagonal."""
    focal = focal_35mm * np.hypot(width, height) / np.hypot(36.0, 24.0)
    return np.array([[focal, 0, (width - 1) / 2], [0, focal, (height - 1) / 2], [0, 0, 1]])


def horizontal_fov_deg(K: np.ndarray, width: int) -> float:
    return float(np.degrees(2 * np.arctan((width / 2) / K[0, 0])))


def projection(K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The 3x4 matrix K [R | t]."""
    return np.asarray(K, np.float64) @ np.hstack([R, np.reshape(t, (3, 1))])


def triangulate(P0: np.ndarray, P1: np.ndarray, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """(N, 3) points seen at pixels x0 (N, 2) by P0 and x1 by P1 (linear, DLT)."""
    if not len(x0):
        return np.zeros((0, 3))
    homogeneous = cv2.triangulatePoints(
        np.asarray(P0, np.float64),
        np.asarray(P1, np.float64),
        np.asarray(x0, np.float64).T,
        np.asarray(x1, np.float64).T,
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        return (homogeneous[:3] / homogeneous[3]).T


def depths(points: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(N,) z of world points in the camera X_cam = R X + t."""
    return (np.asarray(points) @ np.asarray(R).T + np.reshape(t, (1, 3)))[:, 2]


def reprojection_errors(points: np.ndarray, P: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """(N,) pixel distance between projected points and their observations (inf behind)."""
    projected = np.hstack([points, np.ones((len(points), 1))]) @ np.asarray(P).T
    with np.errstate(divide="ignore", invalid="ignore"):
        errors = np.linalg.norm(projected[:, :2] / projected[:, 2:] - pixels, axis=1)
    errors[~(projected[:, 2] > 0)] = np.inf
    return np.where(np.isfinite(errors), errors, np.inf)


@dataclass(frozen=True, eq=False)
class Camera:
    """A camera of a scene: intrinsics, world-to-camera pose, its image and name."""

    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    image: np.ndarray  # (H, W, 3) uint8 RGB, for textured frustums
    name: str

    @property
    def centre(self) -> np.ndarray:
        return -self.R.T @ self.t


@dataclass(frozen=True, eq=False)
class Scene:
    """Triangulated points with colours and their worst reprojection error.

    Attributes:
        cameras: the views, first one at the origin for two-view scenes.
        points: (N, 3) world points in front of every camera that saw them.
        colors: (N, 3) uint8 RGB sampled in the first view of each point.
        errors: (N,) largest reprojection error of each point over its views (pixels).
    """

    cameras: tuple[Camera, ...]
    points: np.ndarray
    colors: np.ndarray
    errors: np.ndarray

    def filtered(self, max_error: float) -> Scene:
        keep = self.errors <= max_error
        return Scene(self.cameras, self.points[keep], self.colors[keep], self.errors[keep])


@dataclass(frozen=True, eq=False)
class TwoViewResult:
    """The outcome of ``two_view_scene``: success, why not, the pose and the scene."""

    success: bool
    reason: str
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    num_inliers: int = 0
    scene: Scene | None = None


def sample_colors(image: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 RGB at the nearest pixels (clamped to the image)."""
    rgb = image if image.ndim == 3 else np.repeat(image[..., None], 3, axis=2)
    cols = np.clip(np.round(pixels[:, 0]).astype(int), 0, rgb.shape[1] - 1)
    rows = np.clip(np.round(pixels[:, 1]).astype(int), 0, rgb.shape[0] - 1)
    return rgb[rows, cols, :3].astype(np.uint8)


def parallax_deg(points: np.ndarray, centre0: np.ndarray, centre1: np.ndarray) -> np.ndarray:
    """(N,) angle at each point between the rays to the two camera centres."""
    ray0, ray1 = points - centre0, points - centre1
    cosine = np.sum(ray0 * ray1, axis=1) / np.maximum(
        np.linalg.norm(ray0, axis=1) * np.linalg.norm(ray1, axis=1), 1e-12
    )
    return np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))


def _points_between(cam0: Camera, cam1: Camera, x0: np.ndarray, x1: np.ndarray):
    """Triangulate; keep points in front of both cameras and seen under at least
    ``MIN_PARALLAX_DEG``; returns points, worst reprojection errors, the x0 kept."""
    P0, P1 = projection(cam0.K, cam0.R, cam0.t), projection(cam1.K, cam1.R, cam1.t)
    points = triangulate(P0, P1, x0, x1)
    finite = np.isfinite(points).all(axis=1)
    points = np.where(finite[:, None], points, 0.0)
    keep = finite & (depths(points, cam0.R, cam0.t) > 0) & (depths(points, cam1.R, cam1.t) > 0)
    keep &= parallax_deg(points, cam0.centre, cam1.centre) >= MIN_PARALLAX_DEG
    points, x0, x1 = points[keep], x0[keep], x1[keep]
    errors = np.maximum(reprojection_errors(points, P0, x0), reprojection_errors(points, P1, x1))
    return points, errors, x0


def two_view_scene(
    image0: np.ndarray,
    image1: np.ndarray,
    matches: Matches,
    K0: np.ndarray,
    K1: np.ndarray,
    threshold: float = 1.0,
    method: str = "magsac",
) -> TwoViewResult:
    """Relative pose from an essential matrix and the triangulated inliers.

    Camera 0 is the world frame; the translation has unit length (scale is unknown).
    """
    fit = EstimatorOptions("essential", method, threshold).fit(
        matches.kpts0, matches.kpts1, matches.confidence, K0, K1
    )
    if not fit.success:
        return TwoViewResult(False, fit.reason)
    R, t, cheiral = relative_pose(fit.matrix, matches.kpts0, matches.kpts1, K0, K1, fit.inliers)
    keep = fit.inliers & cheiral
    if keep.sum() < 5:
        return TwoViewResult(False, f"only {int(keep.sum())} inliers pass the cheirality check")
    cam0 = Camera(np.asarray(K0, float), np.eye(3), np.zeros(3), image0, "image 0")
    cam1 = Camera(np.asarray(K1, float), R, t, image1, "image 1")
    points, errors, x0 = _points_between(cam0, cam1, matches.kpts0[keep], matches.kpts1[keep])
    scene = Scene((cam0, cam1), points, sample_colors(image0, x0), errors)
    return TwoViewResult(True, "", R, t, int(keep.sum()), scene)


def world_to_camera(camera_to_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) of X_cam = R X_world + t from a 3x4 or 4x4 camera-to-world matrix."""
    matrix = np.asarray(camera_to_world, np.float64)[:3]
    R = matrix[:, :3].T
    return R, -R @ matrix[:, 3]


def relative_from_world(R0, t0, R1, t1) -> tuple[np.ndarray, np.ndarray]:
    """Pose of camera 1 relative to camera 0 (X1 = R X0 + t) from world-to-camera poses."""
    R = R1 @ R0.T
    return R, t1 - R @ t0


def triangulate_views(projections: list[np.ndarray], pixels: np.ndarray) -> np.ndarray:
    """(3,) point seen at pixels (V, 2) by V >= 2 cameras (3x4 each): linear least squares."""
    rows = []
    for P, (x, y) in zip(projections, pixels, strict=True):
        rows += [x * P[2] - P[0], y * P[2] - P[1]]
    _, _, vt = np.linalg.svd(np.asarray(rows))
    homogeneous = vt[-1]
    return homogeneous[:3] / homogeneous[3] if abs(homogeneous[3]) > 1e-12 else np.full(3, np.inf)


def track_scene(
    cameras: tuple[Camera, ...], track_ids: np.ndarray, frames: np.ndarray, pixels: np.ndarray
) -> Scene:
    # Cameras along a sequence (world-to-camera poses: metric ones, e.g. KITTI's, or
    # ``chained_poses``) and the tracks seen by them.
    """Every track (observations: ids, camera index, pixel) triangulated from all its
    views; kept when in front of every camera and seen under ``MIN_PARALLAX_DEG`` by its
    two most distant views; coloured from its first view."""
    projections = [projection(c.K, c.R, c.t) for c in cameras]
    points, colors, errors = [], [], []
    order = np.argsort(track_ids, kind="stable")
    ids, frames, pixels = track_ids[order], frames[order], pixels[order]
    starts = np.flatnonzero(np.r_[True, np.diff(ids) != 0])
    for start, end in zip(starts, np.r_[starts[1:], len(ids)], strict=True):
        views, observed = frames[start:end], pixels[start:end]
        if len(views) < 2:
            continue
        point = triangulate_views([projections[v] for v in views], observed)
        if not np.isfinite(point).all():
            continue
        if any(depths(point[None], cameras[v].R, cameras[v].t)[0] <= 0 for v in views):
            continue
        first, last = cameras[views.min()], cameras[views.max()]
        if parallax_deg(point[None], first.centre, last.centre)[0] < MIN_PARALLAX_DEG:
            continue
        worst = max(
            reprojection_errors(point[None], projections[v], xy[None])[0]
            for v, xy in zip(views, observed, strict=True)
        )
        points.append(point)
        colors.append(sample_colors(cameras[views[0]].image, observed[:1])[0])
        errors.append(worst)
    if not points:
        return Scene(cameras, np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0))
    return Scene(cameras, np.array(points), np.array(colors, np.uint8), np.array(errors))


def chained_poses(images, pair_matches: list[Matches], K: np.ndarray, threshold: float = 1.0):
    """World-to-camera poses of a sequence from the essential matrices of consecutive
    frames, chained with unit-length steps (the scale of a monocular sequence is unknown);
    a step that fails keeps the previous pose."""
    poses = [(np.eye(3), np.zeros(3))]
    for i, matches in enumerate(pair_matches):
        result = two_view_scene(images[i], images[i + 1], matches, K, K, threshold)
        R_rel, t_rel = (result.R, result.t) if result.success else (np.eye(3), np.zeros(3))
        R_prev, t_prev = poses[-1]
        poses.append((R_rel @ R_prev, R_rel @ t_prev + t_rel))
    return poses


def intrinsics_for(image: LoadedImage, fov_deg: float | None) -> np.ndarray:
    """An explicit FOV wins, then the EXIF 35 mm focal length, then the default FOV."""
    if fov_deg is None and image.focal_35mm:
        return intrinsics_from_focal_35mm(image.width, image.height, image.focal_35mm)
    return intrinsics_from_fov(image.width, image.height, fov_deg or DEFAULT_FOV_DEG)
