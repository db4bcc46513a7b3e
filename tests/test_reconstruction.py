"""3D geometry apart from viser: triangulation, cheirality, poses, scenes and exports."""

import json
import struct

import numpy as np
import pytest

from matchers.metrics import rotation_error_deg, translation_error_deg
from matchers.reconstruction import (
    Camera,
    Scene,
    depths,
    intrinsics_from_focal_35mm,
    intrinsics_from_fov,
    parallax_deg,
    projection,
    relative_from_world,
    reprojection_errors,
    track_scene,
    triangulate,
    two_view_scene,
    world_to_camera,
)
from matchers.scene_export import write_glb, write_ply
from matchers.types import Matches

RNG = np.random.default_rng(3)
K = intrinsics_from_fov(640, 480, 60)


def rotation_y(degrees):
    a = np.radians(degrees)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def project(points, R, t):
    camera = points @ R.T + t
    return (camera @ K.T)[:, :2] / camera[:, 2:]


def world(count=300):
    return RNG.uniform([-3, -2, 6], [3, 2, 12], (count, 3))


def test_intrinsics():
    assert K[0, 0] == pytest.approx(320 / np.tan(np.radians(30)))
    np.testing.assert_allclose(K[:2, 2], [319.5, 239.5])
    # A 36 mm-equivalent lens on a 3:2 frame: focal = 36 mm / 36 mm * width.
    assert intrinsics_from_focal_35mm(600, 400, 36)[0, 0] == pytest.approx(600)


def test_triangulation_recovers_known_points():
    points = world()
    R, t = rotation_y(10), np.array([-1.0, 0.0, 0.2])
    x0, x1 = project(points, np.eye(3), np.zeros(3)), project(points, R, t)
    estimate = triangulate(projection(K, np.eye(3), np.zeros(3)), projection(K, R, t), x0, x1)
    np.testing.assert_allclose(estimate, points, atol=1e-6)
    assert reprojection_errors(estimate, projection(K, R, t), x1).max() < 1e-6


def test_cheirality_depths_and_points_behind():
    points = np.array([[0.0, 0.0, 5.0], [0.0, 0.0, -5.0]])
    np.testing.assert_allclose(depths(points, np.eye(3), np.zeros(3)), [5.0, -5.0])
    errors = reprojection_errors(points, projection(K, np.eye(3), np.zeros(3)), np.zeros((2, 2)))
    assert np.isfinite(errors[0]) and errors[1] == np.inf
    assert parallax_deg(np.array([[0.0, 0.0, 1.0]]), np.array([-1.0, 0, 0]), np.array([1.0, 0, 0]))[
        0
    ] == pytest.approx(90.0)


def test_pose_conversions():
    R0, t0 = world_to_camera(np.hstack([rotation_y(5), [[1.0], [2.0], [3.0]]]))
    np.testing.assert_allclose(-R0.T @ t0, [1, 2, 3])  # the centre
    R1, t1 = rotation_y(20), np.array([0.5, 0.0, 0.0])
    R, t = relative_from_world(R0, t0, R1, t1)
    X = np.array([0.3, -0.2, 7.0])
    np.testing.assert_allclose(R @ (R0 @ X + t0) + t, R1 @ X + t1)


def test_two_view_scene_recovers_pose_and_structure_up_to_scale():
    points = world()
    R, t = rotation_y(8), np.array([-1.0, 0.05, 0.1])
    x0 = project(points, np.eye(3), np.zeros(3)) + RNG.normal(0, 0.2, (len(points), 2))
    x1 = project(points, R, t) + RNG.normal(0, 0.2, (len(points), 2))
    x1[:40] = RNG.uniform(0, 480, (40, 2))  # outliers
    image = np.zeros((480, 640, 3), np.uint8)
    result = two_view_scene(image, image, Matches(x0, x1, np.ones(len(x0))), K, K)
    assert result.success and result.num_inliers > 230
    assert rotation_error_deg(result.R, R) < 0.3 and translation_error_deg(result.t, t) < 2.0
    scale = np.linalg.norm(t)
    scene = result.scene
    assert len(scene.points) > 200 and scene.colors.shape == (len(scene.points), 3)
    depth_ratio = np.median(scene.points[:, 2]) * scale / np.median(points[40:, 2])
    assert depth_ratio == pytest.approx(1.0, rel=0.05)
    assert (scene.filtered(0.5).errors <= 0.5).all()


def test_two_view_scene_reports_failure():
    few = Matches(RNG.random((3, 2)) * 100, RNG.random((3, 2)) * 100, np.ones(3))
    result = two_view_scene(
        np.zeros((10, 10, 3), np.uint8), np.zeros((10, 10, 3), np.uint8), few, K, K
    )
    assert not result.success and "needs at least" in result.reason


def test_tracks_with_known_poses_triangulate_in_world_frame():
    points = world(200)
    poses = [(rotation_y(2.0 * i), np.array([-0.5 * i, 0.0, 0.0])) for i in range(4)]
    image = np.zeros((480, 640, 3), np.uint8)
    cameras = tuple(Camera(K, R, t, image, f"c{i}") for i, (R, t) in enumerate(poses))
    # Track k is seen by cameras k % 2 .. 3 (2 to 4 views), with a little noise.
    ids, frames, pixels = [], [], []
    for k, point in enumerate(points):
        for view in range(k % 2, 4):
            ids.append(k)
            frames.append(view)
            pixels.append(project(point[None], *poses[view])[0] + RNG.normal(0, 0.1, 2))
    scene = track_scene(cameras, np.array(ids), np.array(frames), np.array(pixels))
    assert len(scene.points) > 190 and len(scene.cameras) == 4
    nearest = np.min(np.linalg.norm(scene.points[:, None] - points[None], axis=2), axis=1)
    assert np.median(nearest) < 0.02 and np.median(scene.errors) < 0.5
    behind = track_scene(
        cameras, np.array([0, 0]), np.array([0, 1]), np.array([[320.0, 240.0], [900.0, 240.0]])
    )
    assert len(behind.points) == 0
    np.testing.assert_allclose(cameras[2].centre, -rotation_y(4.0).T @ [-1.0, 0, 0], atol=1e-9)


def small_scene():
    camera = Camera(K, np.eye(3), np.zeros(3), np.zeros((48, 64, 3), np.uint8), "c0")
    points = world(10)
    return Scene((camera,), points, np.full((10, 3), 200, np.uint8), np.zeros(10))


def test_ply_export(tmp_path):
    scene = small_scene()
    path = tmp_path / "scene.ply"
    write_ply(scene, path)
    header, body = path.read_bytes().split(b"end_header\n")
    assert b"element vertex 10" in header and len(body) == 10 * 15
    vertices = np.frombuffer(body, dtype=[("xyz", "<f4", 3), ("rgb", "u1", 3)])
    np.testing.assert_allclose(vertices["xyz"], scene.points, rtol=1e-6)
    assert (vertices["rgb"] == 200).all()


def test_glb_export_is_valid_gltf(tmp_path):
    scene = small_scene()
    path = tmp_path / "scene.glb"
    write_glb(scene, path)
    data = path.read_bytes()
    magic, version, length = struct.unpack("<III", data[:12])
    assert (magic, version, length) == (0x46546C67, 2, len(data))
    json_length, kind = struct.unpack("<II", data[12:20])
    assert kind == 0x4E4F534A
    document = json.loads(data[20 : 20 + json_length])
    points, colors, lines, _ = document["accessors"]
    assert points["count"] == 10 and colors["normalized"] and lines["count"] == 16
    modes = [p["mode"] for p in document["meshes"][0]["primitives"]]
    assert modes == [0, 1]
    binary_start = 20 + json_length + 8
    stored = np.frombuffer(data[binary_start : binary_start + 120], "<f4").reshape(10, 3)
    np.testing.assert_allclose(stored, scene.points, rtol=1e-6)
