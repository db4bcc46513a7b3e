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
  5. ``screen_pairs``   pairs more than D frames apart (paper: 20) with at least M co-visible
                        tracks (paper: 300) and a mean motion of at least P px (30), verified
                        by RANSAC on F; it counts what each test rejected

``build_tracks`` runs them all and stops with ``JobCancelled`` once its ``cancel`` is set:
checked whenever the matcher takes a frame, after each matched pair, between chunks of
refined tracks and between stages.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Sequence

import numpy as np

from matchers.base import Matcher
from matchers.geometry import EstimatorOptions
from matchers.types import Matches

from .refine import refine_tracks
from .track_types import (
    PAIR_TESTS,
    MergedPoints,
    PairRejections,
    SelectedPair,
    TrackConfig,
    TrackResult,
    Tracks,
)
from .video import Frames

REFINE_CHUNK = 1000  # tracks refined between two checks for cancellation
ADVICE_FITS = 20  # with no pair selected: candidates fitted to find the settings to advise


class JobCancelled(RuntimeError):
    """The job was stopped from outside (its ``cancel`` event was set)."""


def stop_if_cancelled(cancel) -> None:
    """Raise ``JobCancelled`` once ``cancel`` (anything with ``is_set()``, or None) is set."""
    if cancel is not None and cancel.is_set():
        raise JobCancelled("the tracks job was cancelled")


class _CheckedImages(Sequence):
    """The frames as the matcher sees them: each access first checks for cancellation, so
    a matcher that describes every frame before matching any pair (SIFT) stops too."""

    def __init__(self, images: Sequence[np.ndarray], cancel):
        self.images, self.cancel = images, cancel

    def __len__(self) -> int:
        return len(self.images)

    def __getitem__(self, index):
        stop_if_cancelled(self.cancel)
        return self.images[index]


def window_pairs(frame_count: int, next_frames: int) -> list[tuple[int, int]]:
    """The matched pairs: every kept frame a with frames a+1 .. a+K."""
    return [
        (a, b)
        for a in range(frame_count)
        for b in range(a + 1, min(a + 1 + next_frames, frame_count))
    ]


def match_windows(
    frames: Frames,
    matcher: Matcher,
    next_frames: int,
    progress: Callable[[float, str], None] | None = None,
    cancel=None,
) -> dict[tuple[int, int], Matches]:
    """Matches of every kept frame a with frames a+1 .. a+K."""
    images = _CheckedImages(frames.images, cancel)
    return matcher.match_pairs(images, window_pairs(len(frames), next_frames), progress)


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


def screen_pairs(
    tracks: Tracks, frames: Frames, config: TrackConfig
) -> tuple[list[SelectedPair], PairRejections]:
    """Distant pairs with enough co-visible, moving tracks, verified by RANSAC on F; and
    what each test rejected, with advice when none passed (``PairRejections``)."""
    by_frame = [dict(zip(*tracks.in_frame(f), strict=True)) for f in range(len(frames))]
    estimator = EstimatorOptions("fundamental", "magsac", config.ransac_threshold)
    rejected, closest = dict.fromkeys(PAIR_TESTS, 0), {}
    measured = []  # [co-visible, motion, inliers (None: not fitted), kpts0, kpts1] past the gap

    def reject(test: str, value) -> None:
        rejected[test] += 1
        closest[test] = max(closest.get(test, value), value)

    def inliers_of(kpts0, kpts1):
        fit = estimator.fit(kpts0, kpts1)
        return fit, fit.num_inliers if fit.success else 0

    selected = []
    for a in range(len(frames)):
        for b in range(a + 1, len(frames)):
            gap = frames.indices[b] - frames.indices[a]
            if gap <= config.min_frame_gap:
                reject("gap", gap)
                continue
            common = sorted(set(by_frame[a]) & set(by_frame[b]))
            kpts0 = np.array([by_frame[a][t] for t in common]).reshape(-1, 2)
            kpts1 = np.array([by_frame[b][t] for t in common]).reshape(-1, 2)
            motion = float(np.linalg.norm(kpts1 - kpts0, axis=1).mean()) if common else 0.0
            measured.append([len(common), motion, None, kpts0, kpts1])
            if len(common) < config.min_covisible:
                reject("covisible", len(common))
                continue
            if motion < config.min_motion:
                reject("motion", motion)
                continue
            fit, measured[-1][2] = inliers_of(kpts0, kpts1)
            if measured[-1][2] < config.min_covisible // 2:
                reject("verification", measured[-1][2])
                continue
            keep = fit.inliers
            selected.append(
                SelectedPair(
                    a, b, kpts0[keep], kpts1[keep], np.array(common)[keep], len(common), motion
                )
            )
    candidates = len(frames) * (len(frames) - 1) // 2
    advice = {} if selected else _advice(measured, config, closest, inliers_of)
    if not selected and candidates and rejected["gap"] == candidates:
        advice["min_frame_gap"] = closest["gap"] - 1
    return selected, PairRejections(candidates, rejected, closest, advice)


def _advice(measured: list, config: TrackConfig, closest: dict, inliers_of) -> dict:
    """With no pair selected: the loosest M, and the loosest P, that (each changed alone)
    lets a candidate past the gap pass every test. The ``ADVICE_FITS`` most co-visible
    candidates not fitted yet are fitted for it."""
    unfitted = sorted((m for m in measured if m[2] is None), key=lambda m: -m[0])
    for candidate in unfitted[:ADVICE_FITS]:
        candidate[2] = inliers_of(candidate[3], candidate[4])[1]
    fitted = [m for m in measured if m[2]]
    advice = {}
    covisible = [min(c, 2 * i + 1) for c, p, i, *_ in fitted if p >= config.min_motion]
    if covisible:
        advice["min_covisible"] = max(covisible)
    half = config.min_covisible // 2
    motion = [p for c, p, i, *_ in fitted if c >= config.min_covisible and i >= half]
    if motion:
        advice["min_motion"] = math.floor(max(motion) * 10) / 10
    return advice


def select_pairs(tracks: Tracks, frames: Frames, config: TrackConfig) -> list[SelectedPair]:
    """The pairs of ``screen_pairs``, without its counts."""
    return screen_pairs(tracks, frames, config)[0]


def refine_in_chunks(tracks: Tracks, frames: Frames, config: TrackConfig, progress, cancel):
    """``refine_tracks`` on ``REFINE_CHUNK`` tracks at a time (tracks are refined
    independently), checking ``cancel`` and calling ``progress(done_fraction, text)``
    between chunks."""
    bounds = [*np.searchsorted(tracks.track_ids, np.arange(0, tracks.count, REFINE_CHUNK))]
    bounds.append(len(tracks.track_ids))
    points = tracks.points.copy()
    for chunk, (start, stop) in enumerate(itertools.pairwise(bounds)):
        stop_if_cancelled(cancel)
        done = chunk * REFINE_CHUNK
        progress(chunk / (len(bounds) - 1), f"refining tracks: {done} of {tracks.count}")
        points[start:stop] = refine_tracks(tracks.rows(start, stop), frames, config).points
    return tracks.moved_to(points)


def build_tracks(
    frames: Frames,
    matcher: Matcher,
    config: TrackConfig | None = None,
    progress: Callable[[float, str], None] | None = None,
    cancel=None,
) -> TrackResult:
    """The whole pipeline on one sequence (``config``: the ``TrackConfig`` defaults if None).

    Raises:
        JobCancelled: ``cancel`` (anything with ``is_set()``) was set while it ran.
    """
    config = config or TrackConfig()

    def report(fraction: float, text: str) -> None:
        stop_if_cancelled(cancel)
        if progress:
            progress(fraction, text)

    timings = {}
    start = time.perf_counter()
    raw = match_windows(
        frames, matcher, config.next_frames, lambda f, t: report(0.8 * f, t), cancel
    )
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
    report(0.85, f"{tracks.count} tracks")
    start = time.perf_counter()
    if config.refine:
        tracks = refine_in_chunks(
            tracks, frames, config, lambda f, t: report(0.85 + 0.1 * f, t), cancel
        )
    timings["refine"] = time.perf_counter() - start
    report(0.95, "selecting pairs")
    start = time.perf_counter()
    pairs, rejections = screen_pairs(tracks, frames, config)
    timings["select"] = time.perf_counter() - start
    return TrackResult(frames, config, raw, merged, tracks, pairs, timings, rejections)
