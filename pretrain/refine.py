"""Multi-view sub-pixel refinement of tracks without learned weights.

The idea of the paper's transformer refinement, done by correlation: every view of a
track in turn is the reference; a patch around its point is correlated (normalised
cross-correlation) with a small search window around the track's point in every other
view; the reference whose patch agrees best with the others (highest mean peak) wins,
and each other view moves to its sub-pixel correlation peak (re-measured around each
estimate) when that peak is strong.
"""

from __future__ import annotations

import cv2
import numpy as np

from matchers.prepare import to_grey

from .track_types import TrackConfig, Tracks
from .video import Frames

MAX_REFERENCES = 3  # the most confident views tried as reference


def _subpixel_peak(scores: np.ndarray) -> tuple[float, float, float] | None:
    """(dx, dy, peak) of a correlation map's maximum relative to its centre, refined by a
    parabola per axis; None when the maximum lies on the border (not a local peak)."""
    y, x = np.unravel_index(int(np.argmax(scores)), scores.shape)
    if not (0 < x < scores.shape[1] - 1 and 0 < y < scores.shape[0] - 1):
        return None

    def vertex(left, centre, right):
        denominator = left - 2 * centre + right
        return 0.0 if denominator >= 0 else 0.5 * (left - right) / denominator

    dx = vertex(scores[y, x - 1], scores[y, x], scores[y, x + 1])
    dy = vertex(scores[y - 1, x], scores[y, x], scores[y + 1, x])
    centre = (scores.shape[1] - 1) / 2, (scores.shape[0] - 1) / 2
    return x + dx - centre[0], y + dy - centre[1], float(scores[y, x])


def _locate(image, template, start, window, iterations: int = 3):
    """(dx, dy, peak) moving ``start`` onto the template's best match: the correlation
    peak, re-measured around each new estimate (the parabola's bias shrinks with the
    remaining shift); None when no interior peak is found."""
    position = np.asarray(start, np.float64).copy()
    found = None
    for _ in range(iterations):
        search = cv2.getRectSubPix(image, window, tuple(map(float, position)))
        peak = _subpixel_peak(cv2.matchTemplate(search, template, cv2.TM_CCOEFF_NORMED))
        if peak is None:
            return found
        position += peak[:2]
        found = (*(position - start), peak[2])
        if abs(peak[0]) < 0.01 and abs(peak[1]) < 0.01:
            break
    return found


def refine_tracks(tracks: Tracks, frames: Frames, config: TrackConfig) -> Tracks:
    """Tracks with refined points and the offsets each view moved by."""
    grey = [to_grey(image).astype(np.float32) for image in frames.images]
    patch = (config.refine_patch, config.refine_patch)
    window = (config.refine_patch + 2 * config.refine_search,) * 2
    points = tracks.points.copy()
    starts = np.flatnonzero(np.r_[True, np.diff(tracks.track_ids) != 0])
    ends = np.r_[starts[1:], len(tracks.track_ids)]
    for start, end in zip(starts, ends, strict=True):
        members = np.arange(start, end)
        if len(members) < 2:
            continue
        references = members[
            np.argsort(-tracks.confidence[members], kind="stable")[:MAX_REFERENCES]
        ]
        best_score, best_moves = -np.inf, None
        for reference in references:
            template = cv2.getRectSubPix(
                grey[tracks.frames[reference]], patch, tuple(map(float, tracks.points[reference]))
            )
            moves, scores = {}, []
            for other in members:
                if other == reference:
                    continue
                found = _locate(grey[tracks.frames[other]], template, tracks.points[other], window)
                scores.append(found[2] if found else -1.0)
                if found and found[2] >= config.refine_min_ncc:
                    moves[other] = found[:2]
            if np.mean(scores) > best_score:
                best_score, best_moves = float(np.mean(scores)), moves
        for other, (dx, dy) in best_moves.items():
            points[other] += (dx, dy)
    return tracks.moved_to(points)
