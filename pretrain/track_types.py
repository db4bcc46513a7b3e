"""The types of the video pseudo ground truth: its settings, merged points, tracks, the
selected pairs and the whole result (``tracks`` builds them, ``refine`` refines them)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from matchers.types import Matches

from .video import Frames


@dataclass(frozen=True)
class TrackConfig:
    """Settings of the pipeline; the defaults are the paper's."""

    next_frames: int = 10  # K: each frame is matched with its next K kept frames
    pair_ransac_threshold: float | None = 2.0  # drop raw matches off the pair's F (None: keep all)
    dense_cell: int = 8  # dense matchers: one match per cell x cell block of image 0 ...
    dense_min_certainty: float = 0.1  # ... its most certain pixel, when at least this certain
    merge_window: int = 7  # NMS window side in pixels (1: GIM-style, merge within 1 px)
    min_track_length: int = 2  # shorter tracks are dropped
    refine: bool = True  # sub-pixel multi-view refinement
    refine_patch: int = 11  # correlation patch side (pixels)
    refine_search: int = 3  # search radius around the current position (pixels)
    refine_min_ncc: float = 0.8  # a view moves only when its correlation peak is at least this
    min_frame_gap: int = 20  # D: selected pairs are more than D original frames apart
    min_covisible: int = 300  # M: co-visible tracks a pair needs
    min_motion: float = 30.0  # P: mean motion of the co-visible tracks (pixels)
    ransac_threshold: float = 1.0  # epipolar threshold of the F verification (pixels)


@dataclass(frozen=True, eq=False)
class MergedPoints:
    """One frame's merged points and where each raw observation went.

    Attributes:
        points: (n, 2) positions of the kept (most confident) points.
        confidence: (n,) their confidences.
        assignment: (m,) index into ``points`` of each raw observation of the frame.
    """

    points: np.ndarray
    confidence: np.ndarray
    assignment: np.ndarray


@dataclass(frozen=True, eq=False)
class Tracks:
    """Tracks as a table of observations.

    Attributes:
        track_ids: (O,) track of each observation, 0..T-1, stable across stages.
        frames: (O,) kept-frame index of each observation.
        points: (O, 2) positions (after refinement when it ran).
        confidence: (O,) confidence of the merged point behind each observation.
        offsets: (O, 2) refinement moves (zero when refinement did not run or moved nothing).
        rejected: matches not linked because their track would have visited a frame twice.
    """

    track_ids: np.ndarray
    frames: np.ndarray
    points: np.ndarray
    confidence: np.ndarray
    offsets: np.ndarray
    rejected: int = 0

    @property
    def count(self) -> int:
        return int(self.track_ids.max()) + 1 if len(self.track_ids) else 0

    def lengths(self) -> np.ndarray:
        return np.bincount(self.track_ids, minlength=self.count)

    def in_frame(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """(track ids, points) observed in a kept frame."""
        mask = self.frames == frame
        return self.track_ids[mask], self.points[mask]


@dataclass(frozen=True, eq=False)
class SelectedPair:
    """A pseudo ground-truth pair: kept-frame indices, matches and their track ids."""

    frame0: int
    frame1: int
    kpts0: np.ndarray
    kpts1: np.ndarray
    track_ids: np.ndarray
    covisible: int
    mean_motion: float


@dataclass(frozen=True, eq=False)
class TrackResult:
    frames: Frames
    config: TrackConfig
    raw: dict[tuple[int, int], Matches]
    merged: list[MergedPoints]
    tracks: Tracks
    pairs: list[SelectedPair]
    timings: dict[str, float] = field(default_factory=dict)

    def stats(self) -> dict:
        lengths = self.tracks.lengths()
        histogram = np.bincount(lengths, minlength=2)[2:] if len(lengths) else np.zeros(0, int)
        return {
            "frames": len(self.frames),
            "frame_indices": list(self.frames.indices),
            "matched_pairs": len(self.raw),
            "raw_matches": int(sum(len(m) for m in self.raw.values())),
            "merged_points": int(sum(len(m.points) for m in self.merged)),
            "tracks": self.tracks.count,
            "rejected_links": self.tracks.rejected,
            "mean_track_length": float(lengths.mean()) if len(lengths) else 0.0,
            "track_length_histogram": {str(n + 2): int(c) for n, c in enumerate(histogram) if c},
            "selected_pairs": len(self.pairs),
            "pair_matches": [len(p.kpts0) for p in self.pairs],
            "refined_observations": int((np.abs(self.tracks.offsets).sum(axis=1) > 0).sum()),
            "timings_s": {k: round(v, 3) for k, v in self.timings.items()},
            "config": asdict(self.config),
        }
