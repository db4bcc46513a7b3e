"""Score matchers on datasets with the paper's protocol.

Per pair: match, fit the dataset's model with RANSAC (3 px, confidence 0.99999,
2000 iterations, as evaluate_datasets.py; the ``EstimatorOptions`` defaults),
compute the protocol's error (inf when the fit fails). Per dataset and matcher:
success rate and AUC at 5/10/20 px, and for landmark datasets with a target diagonal
(tissue sections) ANHIR rTRE after the fit and after a non-rigid B-spline registration
under the matches, as the paper registers them.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from matchers.base import Matcher
from matchers.deformation import register_nonrigid
from matchers.geometry import EstimatorOptions, symmetric_epipolar_distance, warp_image
from matchers.imageio import load_image
from matchers.metrics import (
    THRESHOLDS,
    aggregate_rtre,
    corner_error,
    exact_auc,
    relative_tre,
    success_rates,
    transfer_errors,
)
from matchers.rotation import match_maybe_turned

from .datasets import Dataset, EvalPair


@dataclass(frozen=True)
class PairResult:
    dataset: str
    pair: str
    matcher: str
    num_matches: int
    num_inliers: int
    chance_inliers: int  # inliers of the same fit on the matches paired at random
    error: float  # pixels; inf when the fit failed
    reason: str  # why the fit failed, empty otherwise
    seconds: float  # matching time
    turns: int | None = None  # quarter turns of image 0 the rotation search chose (None: off)
    rtre: dict[str, float] | None = None  # landmark datasets with a diagonal only
    rtre_nonrigid: dict[str, float] | None = None  # the same after B-spline registration


@dataclass(frozen=True)
class Summary:
    dataset: str
    matcher: str
    pairs: int
    success: dict[float, float]
    auc: dict[float, float]
    rtre: dict[str, float] | None = field(default=None)
    mean_seconds: float = 0.0
    rtre_nonrigid: dict[str, float] | None = field(default=None)


def load_pair_images(pair: EvalPair) -> tuple[np.ndarray, np.ndarray]:
    """(image0, image1) as RGB uint8, with the synthetic warp of image 1 applied."""
    image0 = load_image(pair.path0).rgb
    image1 = load_image(pair.path1).rgb
    if pair.synthetic_H1 is not None:
        image1 = warp_image(image1, pair.synthetic_H1, (image1.shape[1], image1.shape[0]))
    return image0, image1


def evaluate_pair(
    matcher: Matcher,
    matcher_name: str,
    dataset: Dataset,
    pair: EvalPair,
    options: EstimatorOptions | None = None,
    rotation_search: bool = False,
) -> PairResult:
    """Match one pair and score it; ``options`` default to the paper's fit of the
    dataset's model; ``rotation_search`` matches image 0 at four quarter turns and keeps
    the turn with the most inliers."""
    options = options or EstimatorOptions(model=dataset.model)
    image0, image1 = load_pair_images(pair)
    start = time.perf_counter()
    matches, turn = match_maybe_turned(matcher, image0, image1, options, rotation_search)
    seconds = time.perf_counter() - start
    geometry = options.fit(matches.kpts0, matches.kpts1, matches.confidence)
    rtre = rtre_nonrigid = None
    if dataset.protocol == "corners":
        error = corner_error(geometry.matrix, pair.H_0to1, image0.shape[1], image0.shape[0])
    elif dataset.protocol == "landmarks":
        errors = transfer_errors(geometry.matrix, pair.points0, pair.points1)
        error = float(np.mean(errors))
        if pair.diagonal1:
            rtre = relative_tre(errors, pair.diagonal1)
            rtre_nonrigid = _nonrigid_rtre(matches, geometry, options, image0, image1, pair)
    else:
        error = (
            float(np.mean(symmetric_epipolar_distance(pair.points0, pair.points1, geometry.matrix)))
            if geometry.success
            else float("inf")
        )
    return PairResult(
        dataset.name,
        pair.name,
        matcher_name,
        len(matches),
        geometry.num_inliers,
        options.chance_inliers(matches.kpts0, matches.kpts1) if geometry.success else 0,
        error if np.isfinite(error) else float("inf"),
        geometry.reason,
        seconds,
        None if turn is None else turn.turns,
        rtre,
        rtre_nonrigid,
    )


def _nonrigid_rtre(matches, geometry, options, image0, image1, pair) -> dict[str, float]:
    """rTRE after the B-spline registration on top of the affine fit (the affine's own
    rTRE when the fit failed or too few matches support a deformation)."""
    if not geometry.success or options.model != "affine":
        return relative_tre(np.full(len(pair.points0), np.inf), pair.diagonal1)
    registration = register_nonrigid(
        matches.kpts0,
        matches.kpts1,
        (image0.shape[1], image0.shape[0]),
        (image1.shape[1], image1.shape[0]),
        affine=geometry,
        estimator=options,
    )
    moved = registration.transform_points(pair.points0)
    return relative_tre(np.linalg.norm(moved - pair.points1, axis=1), pair.diagonal1)


def evaluate(
    matcher: Matcher,
    matcher_name: str,
    dataset: Dataset,
    options: EstimatorOptions | None = None,
    on_pair: Callable[[PairResult], None] | None = None,
    rotation_search: bool = False,
) -> list[PairResult]:
    """Evaluate one matcher on every pair of a dataset (``options`` and
    ``rotation_search`` as in evaluate_pair)."""
    results = []
    for pair in dataset.pairs:
        result = evaluate_pair(matcher, matcher_name, dataset, pair, options, rotation_search)
        results.append(result)
        if on_pair:
            on_pair(result)
    return results


def summarize(results: Iterable[PairResult], thresholds=THRESHOLDS) -> list[Summary]:
    """One summary per (dataset, matcher), in first-seen order."""
    groups: dict[tuple[str, str], list[PairResult]] = {}
    for result in results:
        groups.setdefault((result.dataset, result.matcher), []).append(result)
    summaries = []
    for (dataset, matcher), group in groups.items():
        errors = [r.error for r in group]
        per_pair_rtre = [r.rtre for r in group if r.rtre is not None]
        nonrigid = [r.rtre_nonrigid for r in group if r.rtre_nonrigid is not None]
        summaries.append(
            Summary(
                dataset,
                matcher,
                len(group),
                success_rates(errors, thresholds),
                exact_auc(errors, thresholds),
                aggregate_rtre(per_pair_rtre) if per_pair_rtre else None,
                float(np.mean([r.seconds for r in group])),
                aggregate_rtre(nonrigid) if nonrigid else None,
            )
        )
    return summaries
