"""When a fit is evidence of the transform: more inliers than chance gives, and no squash.

Both rules read no ground truth; the pipeline warns with them and the pre-alignment's
verification picks its answer with them.
"""

from __future__ import annotations

from .geometry import PLANAR_MODELS, Geometry, stretch

# A fit is trusted only with clearly more inliers than the same fit finds on the matches
# paired at random. The factor was chosen on fresh synthetic pairs: at 2x
# bench/reliability_calibration.py flags 76 of 79 wrong and 5 of 149 right homographies
# (ELoFTR-tiny and SIFT, with and without cross-modal stimulus). On the evaluation sets
# afterwards (eval's pairs.csv, right = within 10 px) it flags 40 of 52 wrong and 0 of 29
# right ELoFTR-tiny fits, 184 of 188 wrong and 3 of 23 right SIFT, ORB and AKAZE fits.
RELIABLE_FACTOR = 2.0
# A planar fit stretching image 0 more unevenly than this (at its centre) is flagged; true
# transforms of the development data stay below 1.6 (SRIF 1.0, Oxford graf 1.6).
MAX_STRETCH = 3.0


def beats_chance(geometry: Geometry, chance_inliers: int) -> bool:
    """Whether the fit has clearly more inliers than the same fit finds on its matches
    paired at random (``EstimatorOptions.chance_inliers``)."""
    return geometry.num_inliers >= RELIABLE_FACTOR * chance_inliers


def squash_ratio(geometry: Geometry, size0: tuple[int, int]) -> float | None:
    """How many times more a planar fit stretches image 0 (``size0`` = (W0, H0)) in one
    direction than in the other at its centre, when that is more than ``MAX_STRETCH``;
    None otherwise (and for other models)."""
    if not geometry.success or geometry.model not in PLANAR_MODELS:
        return None
    ratio = stretch(geometry.matrix, (size0[0] / 2, size0[1] / 2))
    return ratio if ratio > MAX_STRETCH else None
