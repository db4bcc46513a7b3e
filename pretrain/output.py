"""The pipeline's files: pseudo ground-truth pairs (.npz) and statistics (.json).

``pairs.npz`` layout (P selected pairs, N matches in all):
  frame_names     (F,) str    names of the kept frames
  frame_indices   (F,) int64  their original frame numbers
  image_size      (2,) int64  (width, height) of the frames
  pairs           (P, 2) int64  kept-frame indices (i0, i1) of each pair, i0 < i1
  pair_offsets    (P + 1,) int64  matches of pair p are rows pair_offsets[p]:pair_offsets[p+1]
  kpts0, kpts1    (N, 2) float32  pixels in frame i0 and i1, (x, y), (0, 0) = centre of the
                  top-left pixel
  track_ids       (N,) int64  the track behind each match
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .tracks import TrackResult


def write_outputs(result: TrackResult, folder: Path) -> tuple[Path, Path]:
    """Write pairs.npz and stats.json into ``folder``; returns their paths."""
    folder.mkdir(parents=True, exist_ok=True)
    pairs = result.pairs
    counts = [len(p.kpts0) for p in pairs]
    height, width = result.frames.images[0].shape[:2]
    empty = np.zeros((0, 2), np.float32)
    arrays = {
        "frame_names": np.array(result.frames.names),
        "frame_indices": np.array(result.frames.indices, np.int64),
        "image_size": np.array([width, height], np.int64),
        "pairs": np.array([[p.frame0, p.frame1] for p in pairs], np.int64).reshape(-1, 2),
        "pair_offsets": np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        "kpts0": np.vstack([p.kpts0 for p in pairs]).astype(np.float32) if pairs else empty,
        "kpts1": np.vstack([p.kpts1 for p in pairs]).astype(np.float32) if pairs else empty,
        "track_ids": (
            np.concatenate([p.track_ids for p in pairs]).astype(np.int64)
            if pairs
            else np.zeros(0, np.int64)
        ),
    }
    npz_path, json_path = folder / "pairs.npz", folder / "stats.json"
    np.savez_compressed(npz_path, **arrays)
    json_path.write_text(json.dumps(result.stats(), indent=2))
    return npz_path, json_path


def read_pairs(path: Path) -> list[dict]:
    """pairs.npz back as one dict per pair: frames, kpts0, kpts1, track_ids."""
    data = np.load(path)
    offsets = data["pair_offsets"]
    return [
        {
            "frames": tuple(int(v) for v in data["pairs"][p]),
            "kpts0": data["kpts0"][offsets[p] : offsets[p + 1]],
            "kpts1": data["kpts1"][offsets[p] : offsets[p + 1]],
            "track_ids": data["track_ids"][offsets[p] : offsets[p + 1]],
        }
        for p in range(len(data["pairs"]))
    ]
