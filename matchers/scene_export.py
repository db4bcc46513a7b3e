"""A reconstructed ``Scene`` as files other tools open: PLY (points) and GLB (points and
camera frustums as lines), both in the scene's world frame (OpenCV axes, y down)."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from .reconstruction import Camera, Scene


def write_ply(scene: Scene, path: Path) -> None:
    """Binary little-endian PLY with x, y, z (float32) and red, green, blue (uint8)."""
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"comment MatchAnything Studio: {len(scene.cameras)} cameras, OpenCV axes\n"
        f"element vertex {len(scene.points)}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    vertices = np.zeros(len(scene.points), dtype=[("xyz", "<f4", 3), ("rgb", "u1", 3)])
    vertices["xyz"] = scene.points
    vertices["rgb"] = scene.colors
    Path(path).write_bytes(header.encode("ascii") + vertices.tobytes())


def frustum_lines(camera: Camera, depth: float) -> np.ndarray:
    """(16, 3) segment end points: the camera centre to the four image corners at ``depth``,
    and the rectangle joining them."""
    height, width = camera.image.shape[:2]
    pixels = np.array([[0, 0, 1], [width, 0, 1], [width, height, 1], [0, height, 1]], float)
    rays = pixels @ np.linalg.inv(camera.K).T * depth  # camera frame
    corners = (rays - camera.t) @ camera.R  # R^T (x - t) for each row
    centre = camera.centre
    segments = []
    for i in range(4):
        segments += [centre, corners[i], corners[i], corners[(i + 1) % 4]]
    return np.array(segments)


def write_glb(scene: Scene, path: Path, frustum_depth: float | None = None) -> None:
    """glTF 2.0 binary: one mesh with a POINTS primitive (coloured) and a LINES primitive
    (the camera frustums, white)."""
    if frustum_depth is None:
        frustum_depth = scene_extent(scene) * 0.05
    lines = (
        np.vstack([frustum_lines(c, frustum_depth) for c in scene.cameras])
        if scene.cameras
        else np.zeros((0, 3))
    )
    parts = [
        scene.points.astype("<f4"),
        np.hstack([scene.colors, np.full((len(scene.colors), 1), 255)]).astype(np.uint8),
        lines.astype("<f4"),
        np.full((len(lines), 4), 255, np.uint8),
    ]
    blob, views, offset = b"", [], 0
    for part in parts:
        data = part.tobytes()
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(data)})
        blob += data
        offset += len(data)
    accessors = []
    for index, part in enumerate(parts):
        accessor = {
            "bufferView": index,
            "count": len(part),
            "type": "VEC3" if index % 2 == 0 else "VEC4",
        }
        if index % 2 == 0:
            accessor["componentType"] = 5126  # float32
            bounds = part if len(part) else np.zeros((1, 3))
            accessor["min"] = bounds.min(axis=0).tolist()
            accessor["max"] = bounds.max(axis=0).tolist()
        else:
            accessor.update(componentType=5121, normalized=True)  # uint8 RGBA
        accessors.append(accessor)
    primitives = [{"attributes": {"POSITION": 0, "COLOR_0": 1}, "mode": 0}]
    if len(lines):
        primitives.append({"attributes": {"POSITION": 2, "COLOR_0": 3}, "mode": 1})
    document = {
        "asset": {"version": "2.0", "generator": "MatchAnything Studio"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": primitives}],
        "buffers": [{"byteLength": len(blob)}],
        "bufferViews": views,
        "accessors": accessors,
    }
    text = json.dumps(document).encode()
    text += b" " * (-len(text) % 4)
    blob += b"\0" * (-len(blob) % 4)
    chunks = (
        struct.pack("<II", len(text), 0x4E4F534A)
        + text
        + struct.pack("<II", len(blob), 0x004E4942)
        + blob
    )
    Path(path).write_bytes(struct.pack("<III", 0x46546C67, 2, 12 + len(chunks)) + chunks)


def scene_extent(scene: Scene) -> float:
    """A robust size of the scene: the 90th percentile distance of points and cameras
    from their median."""
    positions = [scene.points] + [c.centre[None] for c in scene.cameras]
    everything = np.vstack([p for p in positions if len(p)])
    distance = np.linalg.norm(everything - np.median(everything, axis=0), axis=1)
    return float(np.percentile(distance, 90)) or 1.0
