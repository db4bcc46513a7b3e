"""The types of the video pseudo ground truth: its settings, merged points, tracks, the
selected pairs and the whole result (``tracks`` builds them, ``refine`` refines them)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from matchers.types import Matches

from .video import Frames


@dataclass(frozen=True)
class TrackConfig:
    """Settings of the pipeline; the defaults are the paper's except M (``min_covisible``)."""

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
    # M: co-visible tracks a pair needs. The paper's 300 assumes thousands of matches per
    # frame pair; the default ELoFTR-tiny keeps about 190 per KITTI pair (SIFT 115), so 300
    # rejects every pair more than D frames apart there (the best has 273).
    min_covisible: int = 100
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

    def rows(self, start: int, stop: int) -> Tracks:
        """The observations ``start:stop`` (whole tracks when cut at track boundaries)."""
        part = slice(start, stop)
        return Tracks(
            self.track_ids[part],
            self.frames[part],
            self.points[part],
            self.confidence[part],
            self.offsets[part],
            self.rejected,
        )

    def moved_to(self, points: np.ndarray) -> Tracks:
        """These tracks with their points refined to ``points`` (the offsets the moves)."""
        moves = points - self.points
        return Tracks(self.track_ids, self.frames, points, self.confidence, moves, self.rejected)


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


PAIR_TESTS = ("gap", "covisible", "motion", "verification")  # in the order they are applied
_REJECTED = {  # what a test rejected: n candidates, v the closest one's value, c the config
    "gap": "the gap test rejected {n} (at most {c.min_frame_gap} frames apart)",
    "covisible": "co-visibility rejected {n} (fewer than {c.min_covisible} co-visible tracks; "
    "the most: {v})",
    "motion": "motion rejected {n} (mean motion under {c.min_motion:g} px; the most: {v:.1f} px)",
    "verification": "the F check rejected {n} (fewer than {half} inliers at "
    "{c.ransac_threshold:g} px; the most: {v})",
}
_ADVICE = {  # a setting of ``PairRejections.advice``, as the app and the CLI name it
    "min_frame_gap": "frames apart (D) {:g}",
    "min_covisible": "co-visible tracks (M) {:g}",
    "min_motion": "mean motion (P) {:g} px",
}


@dataclass(frozen=True, eq=False)
class PairRejections:
    """What pair selection did with its candidates (every two kept frames): each rejected
    candidate counts for the first test it failed, in ``PAIR_TESTS`` order.

    Attributes:
        candidates: pairs of kept frames considered.
        rejected: test -> candidates it rejected (gap: at most D frames apart; covisible:
            fewer than M co-visible tracks; motion: mean motion under P px; verification:
            no F fit with at least M/2 inliers).
        closest: test -> the value of its rejected candidate closest to passing (the
            farthest gap, the most co-visible tracks, the largest motion, the most inliers).
        advice: when no pair passed, ``TrackConfig`` field -> the loosest value that, changed
            alone, lets a candidate pass every test (D only when the gap rejected all).
    """

    candidates: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(PAIR_TESTS, 0))
    closest: dict[str, float] = field(default_factory=dict)
    advice: dict[str, float] = field(default_factory=dict)

    def reason(self, config: TrackConfig) -> str:
        """Which tests rejected the candidates and the settings to try, in one paragraph."""
        parts = [
            _REJECTED[test].format(
                n=count, v=self.closest[test], c=config, half=config.min_covisible // 2
            )
            for test, count in self.rejected.items()
            if count
        ]
        text = f"Of {self.candidates} candidate pairs, " + ", ".join(parts) + "."
        tries = [_ADVICE[name].format(value) for name, value in self.advice.items()]
        if tries:
            text += " Try " + ", or ".join(tries) + "."
        if self.candidates and self.rejected["gap"] == self.candidates:
            text += " Or keep more frames (a smaller interval, more frames at most)."
        return text

    def as_dict(self) -> dict:
        return {
            "candidates": self.candidates,
            "rejected": dict(self.rejected),
            "closest": dict(self.closest),
            "advice": dict(self.advice),
        }


@dataclass(frozen=True, eq=False)
class TrackResult:
    frames: Frames
    config: TrackConfig
    raw: dict[tuple[int, int], Matches]
    merged: list[MergedPoints]
    tracks: Tracks
    pairs: list[SelectedPair]
    timings: dict[str, float] = field(default_factory=dict)
    rejections: PairRejections = field(default_factory=PairRejections)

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
            "pair_rejections": self.rejections.as_dict(),
            "pair_matches": [len(p.kpts0) for p in self.pairs],
            "refined_observations": int((np.abs(self.tracks.offsets).sum(axis=1) > 0).sum()),
            "timings_s": {k: round(v, 3) for k, v in self.timings.items()},
            "config": asdict(self.config),
        }
