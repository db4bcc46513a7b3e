"""Video pseudo ground truth: coarse-to-fine point tracks (MatchAnything, Methods "Video
Sequences"; supplement "Video sequences dataset").

Stages, each a function with its own output so that a view can show it:
  1. ``match_windows``  each frame with its next K frames (paper: 10); dense matchers are
                        sampled for confidence and coverage; each pair's matches are
                        checked against their own fundamental matrix
  2. ``merge_points``   per frame, all its matched points merged by non-maximum suppression
                        in a window (paper: 7x7; GIM-style ablation: 1 px), most confident kept
  3. ``link_tracks``    union-find over the matches between merged points, most confident
                        first; a link that would make a track visit a frame twice is rejected
  4. ``refine_tracks``  (refine.py) sub-pixel multi-view patch correlation
  5. ``select_pairs``   pairs more than D frames apart (paper: 20) with at least M co-visible
                        tracks (300) and a mean motion of at least P px (30), verified by
                        RANSAC on F
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from matchers.base import Matcher
from matchers.geometry import EstimatorOptions
from matchers.types import Matches

from .refine import refine_tracks
from .track_types import MergedPoints, SelectedPair, TrackConfig, TrackResult, Tracks
from .video import Frames


def match_windows(
    frames: Frames,
    matcher: Matcher,
    next_frames: int,
    progress: Callable[[float, str], None] | None = None,
) -> dict[tuple[int, int], Matches]:
    """Matches of every kept frame a with frames a+1 .. a+K."""
    pairs = [
        (a, b)
        for a in range(len(frames))
        for b in range(a + 1, min(a + 1 + next_frames, len(frames)))
    ]
    return matcher.match_pairs(list(frames.images), pairs, progress)


def coverage_sample(matches: Matches, cell: int, min_certainty: float) -> Matches:
    """Sparse matches from a dense warp: in every ``cell`` x ``cell`` block of image 0 the
    most certain pixel, kept when its certainty reaches ``min_certainty``, and where the
    warp sends it. Sparse matches pass through unchanged."""
    if not matches.is_dense:
        return matches
    certainty = np.asarray(matches.certainty, np.float32)
    height, width = certainty.shape
    rows, cols = -(-height // cell), -(-width // cell)
    padded = np.full((rows * cell, cols * cell), -1.0, np.float32)
    padded[:height, :width] = certainty
    blocks = padded.reshape(rows, cell, cols, cell).transpose(0, 2, 1, 3).reshape(rows, cols, -1)
    best = blocks.argmax(axis=2)
    y = (np.arange(rows)[:, None] * cell + best // cell).ravel()
    x = (np.arange(cols)[None, :] * cell + best % cell).ravel()
    score = blocks.max(axis=2).ravel()
    keep = score >= min_certainty
    y, x = y[keep], x[keep]
    return Matches(np.stack([x, y], axis=1), matches.warp[y, x], score[keep])


def verify_pairs(raw: dict[tuple[int, int], Matches], threshold: float | None):
    """Each pair's matches that agree with a fundamental matrix fitted to them (MAGSAC++);
    pairs too small to fit keep nothing. None keeps everything."""
    if threshold is None:
        return raw
    estimator = EstimatorOptions("fundamental", "magsac", threshold)
    verified = {}
    for pair, matches in raw.items():
        fit = estimator.fit(matches.kpts0, matches.kpts1, matches.confidence)
        verified[pair] = matches.subset(fit.inliers) if fit.success else Matches.empty()
    return verified


def _observations(raw: dict[tuple[int, int], Matches], frame_count: int):
    """Per frame: raw points (m, 2), confidences (m,), and for each pair the slice of
    its matches within frame a's and frame b's observation lists."""
    points = [[] for _ in range(frame_count)]
    confidence = [[] for _ in range(frame_count)]
    counts = [0] * frame_count
    slices = {}
    for (a, b), matches in raw.items():
        n = len(matches)
        slices[(a, b)] = (counts[a], counts[b])
        points[a].append(matches.kpts0)
        points[b].append(matches.kpts1)
        confidence[a].append(matches.confidence)
        confidence[b].append(matches.confidence)
        counts[a] += n
        counts[b] += n
    stacked = [
        (
            np.vstack(p) if p else np.zeros((0, 2), np.float32),
            np.concatenate(c) if c else np.zeros(0, np.float32),
        )
        for p, c in zip(points, confidence, strict=True)
    ]
    return stacked, slices


def non_maximum_merge(points: np.ndarray, confidence: np.ndarray, window: int) -> MergedPoints:
    """Keep the most confident point of every ``window`` x ``window`` neighbourhood; every
    other point is assigned to the kept point that suppressed it (Chebyshev distance
    < window / 2; window 1 merges points closer than 1 px, as GIM does)."""
    radius = window / 2.0
    order = np.argsort(-confidence, kind="stable")
    cell = max(radius, 1e-6)
    grid: dict[tuple[int, int], list[int]] = {}
    kept: list[int] = []
    assignment = np.empty(len(points), np.int64)
    for index in order:
        x, y = points[index]
        cx, cy = int(np.floor(x / cell)), int(np.floor(y / cell))
        owner = -1
        best = np.inf
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for k in grid.get((cx + dx, cy + dy), ()):
                    px, py = points[kept[k]]
                    distance = max(abs(px - x), abs(py - y))
                    if distance < radius and distance < best:
                        owner, best = k, distance
        if owner < 0:
            owner = len(kept)
            kept.append(index)
            grid.setdefault((cx, cy), []).append(owner)
        assignment[index] = owner
    kept_array = np.array(kept, np.int64)
    return MergedPoints(points[kept_array].reshape(-1, 2), confidence[kept_array], assignment)


def merge_points(raw: dict[tuple[int, int], Matches], frame_count: int, window: int):
    """Per-frame merged points, and per pair the merged-point indices of its matches."""
    observations, slices = _observations(raw, frame_count)
    merged = [non_maximum_merge(p, c, window) for p, c in observations]
    links = {}
    for (a, b), matches in raw.items():
        start_a, start_b = slices[(a, b)]
        n = len(matches)
        links[(a, b)] = (
            merged[a].assignment[start_a : start_a + n],
            merged[b].assignment[start_b : start_b + n],
        )
    return merged, links


class _TrackUnion:
    """Union-find over merged points that never joins two sets seeing the same frame."""

    def __init__(self, frames: np.ndarray):
        self.parent = np.arange(len(frames))
        self.frames = [{int(f)} for f in frames]

    def find(self, node: int) -> int:
        root = node
        while self.parent[root] != root:
            root = self.parent[root]
        while self.parent[node] != root:
            self.parent[node], node = root, self.parent[node]
        return root

    def union(self, a: int, b: int) -> bool:
        """Join the sets of a and b; False (nothing joined) when they share a frame."""
        root_a, root_b = self.find(a), self.find(b)
        if root_a == root_b:
            return True
        if self.frames[root_a] & self.frames[root_b]:
            return False
        if len(self.frames[root_a]) < len(self.frames[root_b]):
            root_a, root_b = root_b, root_a
        self.parent[root_b] = root_a
        self.frames[root_a] |= self.frames[root_b]
        self.frames[root_b] = set()
        return True


def link_tracks(
    merged: list[MergedPoints], links: dict, confidences: dict, min_length: int = 2
) -> Tracks:
    """Connected components of merged points joined by matches, most confident matches
    first. A match that would make a track visit a frame twice is rejected (counted in
    ``Tracks.rejected``), so no track holds two points of one frame."""
    offsets = np.cumsum([0] + [len(m.points) for m in merged])
    frames = np.concatenate([np.full(len(m.points), f) for f, m in enumerate(merged)]).astype(
        np.int64
    )
    union = _TrackUnion(frames)
    edges = [
        (float(c), int(u), int(v))
        for pair, (nodes_a, nodes_b) in links.items()
        for c, u, v in zip(
            confidences[pair], nodes_a + offsets[pair[0]], nodes_b + offsets[pair[1]], strict=True
        )
    ]
    edges.sort(key=lambda edge: -edge[0])
    rejected = sum(not union.union(u, v) for _, u, v in edges)
    roots = np.array([union.find(n) for n in range(int(offsets[-1]))], np.int64)
    points = np.vstack([m.points for m in merged]) if offsets[-1] else np.zeros((0, 2))
    confidence = np.concatenate([m.confidence for m in merged]) if offsets[-1] else np.zeros(0)
    _, component = np.unique(roots, return_inverse=True)
    sizes = np.bincount(component)
    valid = sizes >= min_length
    keep = valid[component]
    renumber = -np.ones(len(sizes), np.int64)
    renumber[valid] = np.arange(int(valid.sum()))
    order = np.lexsort((frames[keep], renumber[component[keep]]))
    return Tracks(
        track_ids=renumber[component[keep]][order],
        frames=frames[keep][order],
        points=points[keep][order].astype(np.float64),
        confidence=confidence[keep][order],
        offsets=np.zeros((int(keep.sum()), 2)),
        rejected=rejected,
    )


def select_pairs(tracks: Tracks, frames: Frames, config: TrackConfig) -> list[SelectedPair]:
    """Distant pairs with enough co-visible, moving tracks, verified by RANSAC on F."""
    by_frame = [dict(zip(*tracks.in_frame(f), strict=True)) for f in range(len(frames))]
    estimator = EstimatorOptions("fundamental", "magsac", config.ransac_threshold)
    selected = []
    for a in range(len(frames)):
        for b in range(a + 1, len(frames)):
            if frames.indices[b] - frames.indices[a] <= config.min_frame_gap:
                continue
            common = sorted(set(by_frame[a]) & set(by_frame[b]))
            if len(common) < config.min_covisible:
                continue
            kpts0 = np.array([by_frame[a][t] for t in common])
            kpts1 = np.array([by_frame[b][t] for t in common])
            motion = float(np.linalg.norm(kpts1 - kpts0, axis=1).mean())
            if motion < config.min_motion:
                continue
            fit = estimator.fit(kpts0, kpts1)
            if not fit.success or fit.num_inliers < config.min_covisible // 2:
                continue
            inliers = fit.inliers
            selected.append(
                SelectedPair(
                    a,
                    b,
                    kpts0[inliers],
                    kpts1[inliers],
                    np.array(common)[inliers],
                    len(common),
                    motion,
                )
            )
    return selected


def build_tracks(
    frames: Frames,
    matcher: Matcher,
    config: TrackConfig | None = None,
    progress: Callable[[float, str], None] | None = None,
) -> TrackResult:
    """The whole pipeline on one sequence (``config``: the ``TrackConfig`` defaults if None)."""
    config = config or TrackConfig()

    def report(fraction: float, text: str) -> None:
        if progress:
            progress(fraction, text)

    timings = {}
    start = time.perf_counter()
    raw = match_windows(frames, matcher, config.next_frames, lambda f, t: report(0.8 * f, t))
    raw = {
        pair: coverage_sample(m, config.dense_cell, config.dense_min_certainty)
        for pair, m in raw.items()
    }
    raw = verify_pairs(raw, config.pair_ransac_threshold)
    timings["match"] = time.perf_counter() - start
    start = time.perf_counter()
    merged, links = merge_points(raw, len(frames), config.merge_window)
    timings["merge"] = time.perf_counter() - start
    start = time.perf_counter()
    tracks = link_tracks(
        merged, links, {pair: m.confidence for pair, m in raw.items()}, config.min_track_length
    )
    timings["link"] = time.perf_counter() - start
    report(0.85, f"{tracks.count} tracks; refining")
    start = time.perf_counter()
    if config.refine:
        tracks = refine_tracks(tracks, frames, config)
    timings["refine"] = time.perf_counter() - start
    report(0.95, "selecting pairs")
    start = time.perf_counter()
    pairs = select_pairs(tracks, frames, config)
    timings["select"] = time.perf_counter() - start
    return TrackResult(frames, config, raw, merged, tracks, pairs, timings)
