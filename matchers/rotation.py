"""Rotation search for pairs whose relative orientation is unknown (satellite and aerial
images, tissue sections placed any way on the slide).

Learned matchers tolerate moderate rotation only (the shipped ELoFTR-tiny was trained
within +-60 degrees), so image 0 is matched turned by 0, 90, 180 and 270 degrees and the
turn whose fit has the most inliers wins: any relative rotation is then within 45 degrees
of one of the four. The matches come back in the original pixels of image 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import Matcher, Progress
from .geometry import EstimatorOptions
from .types import Matches

TURNS = (0, 1, 2, 3)  # quarter turns, counter-clockwise as displayed (np.rot90)


@dataclass(frozen=True)
class TurnChoice:
    """Which turn of image 0 matched best.

    Attributes:
        turns: quarter turns (counter-clockwise) of image 0 whose matches were kept.
        inliers: the fit's inliers at each of ``TURNS``.
    """

    turns: int
    inliers: tuple[int, ...]

    @property
    def degrees(self) -> int:
        return 90 * self.turns


def turn_image(image: np.ndarray, turns: int) -> np.ndarray:
    """``image`` turned ``turns`` quarter turns counter-clockwise."""
    return np.ascontiguousarray(np.rot90(image, turns))


def unturn_points(points: np.ndarray, turns: int, width: int, height: int) -> np.ndarray:
    """(N, 2) points of the image turned ``turns`` quarter turns -> the same points in the
    original ``width`` x ``height`` image (pixel centres map to pixel centres)."""
    x, y = np.asarray(points, np.float64).reshape(-1, 2).T
    back = {
        0: (x, y),
        1: (width - 1 - y, x),
        2: (width - 1 - x, height - 1 - y),
        3: (y, height - 1 - x),
    }[turns % 4]
    return np.stack(back, axis=1).astype(np.float32)


def unturn_matches(matches: Matches, turns: int, width: int, height: int) -> Matches:
    """Matches found with image 0 turned, in the original image 0's pixels (a dense warp
    and certainty are turned back onto its grid)."""
    warp, certainty = (
        None if a is None else np.ascontiguousarray(np.rot90(a, -turns))
        for a in (matches.warp, matches.certainty)
    )
    return Matches(
        unturn_points(matches.kpts0, turns, width, height),
        matches.kpts1,
        matches.confidence,
        warp,
        certainty,
    )


def search_rotation(
    matcher: Matcher,
    image0: np.ndarray,
    image1: np.ndarray,
    options: EstimatorOptions,
    K0: np.ndarray | None = None,
    K1: np.ndarray | None = None,
    progress: Progress | None = None,
) -> tuple[Matches, TurnChoice]:
    """Match image 0 at each of ``TURNS`` against image 1 and keep the matches whose
    ``options`` fit has the most inliers (the smaller turn on a tie); four times the
    matching time. ``progress(fraction, stage)`` as in ``Matcher.match``."""
    height, width = image0.shape[:2]
    found, inliers = [], []
    for turns in TURNS:

        def report(fraction, stage, turns=turns):
            progress((turns + fraction) / len(TURNS), f"image 0 turned {90 * turns}°: {stage}")

        matches = matcher.match(turn_image(image0, turns), image1, report if progress else None)
        matches = unturn_matches(matches, turns, width, height)
        geometry = options.fit(matches.kpts0, matches.kpts1, matches.confidence, K0, K1)
        found.append(matches)
        inliers.append(geometry.num_inliers)
    best = int(np.argmax(inliers))
    return found[best], TurnChoice(best, tuple(inliers))


def match_maybe_turned(
    matcher: Matcher,
    image0: np.ndarray,
    image1: np.ndarray,
    options: EstimatorOptions,
    rotation_search: bool,
    K0: np.ndarray | None = None,
    K1: np.ndarray | None = None,
    progress: Progress | None = None,
) -> tuple[Matches, TurnChoice | None]:
    """``search_rotation`` when ``rotation_search``, else a plain match (no choice)."""
    if rotation_search:
        return search_rotation(matcher, image0, image1, options, K0, K1, progress)
    return matcher.match(image0, image1, progress), None
