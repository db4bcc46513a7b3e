"""Score matchers on datasets with the paper's protocol.

Per pair: register it through the pair pipeline (``matchers.pipeline.match_pair``) with
the dataset's model fitted by RANSAC (3 px, confidence 0.99999, 2000 iterations, as
evaluate_datasets.py; the ``EstimatorOptions`` defaults), compute the protocol's error
(inf when the fit fails). Per dataset and matcher:
success rate and AUC at 5/10/20 px, and for landmark datasets with a target diagonal
(tissue sections) ANHIR rTRE after the fit and after a non-rigid B-spline registration
under the matches, as the paper registers them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace

import numpy as np

from matchers.base import Matcher
from matchers.geometry import SUPPORTED_METHODS, symmetric_epipolar_distance, warp_image
from matchers.imageio import LoadedImage, load_image
from matchers.metrics import (
    THRESHOLDS,
    aggregate_rtre,
    corner_error,
    exact_auc,
    relative_tre,
    success_rates,
    transfer_errors,
)
from matchers.pipeline import PairOutcome, match_pair
from matchers.settings import MatchSettings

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


def load_pair_images(pair: EvalPair) -> tuple[LoadedImage, LoadedImage]:
    """(image0, image1), with the synthetic warp of image 1 applied."""
    image0, image1 = load_image(pair.path0), load_image(pair.path1)
    if pair.synthetic_H1 is not None:
        size = (image1.width, image1.height)
        rgb = warp_image(image1.rgb, pair.synthetic_H1, size)
        rgb.setflags(write=False)
        image1 = replace(image1, rgb=rgb, original=rgb)
    return image0, image1


def dataset_settings(
    settings: MatchSettings | str, dataset: Dataset, model: str | None = None
) -> MatchSettings:
    """``settings`` (or a matcher name with the default settings) fitting ``model``, else
    the dataset's own model, with the method kept when that model supports it."""
    if isinstance(settings, str):
        settings = MatchSettings(settings)
    model = model or dataset.model
    method = settings.estimator.method
    return settings.with_estimator(
        model=model, method=method if method in SUPPORTED_METHODS[model] else "ransac"
    )


def evaluate_pair(
    matcher: Matcher, settings: MatchSettings, dataset: Dataset, pair: EvalPair
) -> PairResult:
    """Register one pair through the pair pipeline (``matcher`` built for
    ``settings.matcher``) and score it with the dataset's protocol."""
    image0, image1 = load_pair_images(pair)
    outcome = match_pair(image0, image1, matcher, settings)
    geometry = outcome.geometry
    rtre = rtre_nonrigid = None
    if dataset.protocol == "corners":
        error = corner_error(geometry.matrix, pair.H_0to1, image0.width, image0.height)
    elif dataset.protocol == "landmarks":
        errors = transfer_errors(geometry.matrix, pair.points0, pair.points1)
        error = float(np.mean(errors))
        if pair.diagonal1:
            rtre = relative_tre(errors, pair.diagonal1)
            rtre_nonrigid = _nonrigid_rtre(outcome, pair)
    else:
        error = (
            float(np.mean(symmetric_epipolar_distance(pair.points0, pair.points1, geometry.matrix)))
            if geometry.success
            else float("inf")
        )
    return PairResult(
        dataset.name,
        pair.name,
        settings.matcher,
        len(outcome.matches),
        geometry.num_inliers,
        outcome.chance_inliers if geometry.success else 0,
        error if np.isfinite(error) else float("inf"),
        geometry.reason,
        outcome.match_seconds,
        rtre,
        rtre_nonrigid,
    )


def _nonrigid_rtre(outcome: PairOutcome, pair: EvalPair) -> dict[str, float]:
    """rTRE after the B-spline registration on top of the affine fit (the affine's own
    rTRE when too few matches support a deformation; inf when there is no affine)."""
    registration = replace(outcome, settings=replace(outcome.settings, nonrigid=True)).registration
    if registration is None:
        return relative_tre(np.full(len(pair.points0), np.inf), pair.diagonal1)
    moved = registration.transform_points(pair.points0)
    return relative_tre(np.linalg.norm(moved - pair.points1, axis=1), pair.diagonal1)


def evaluate(
    matcher: Matcher,
    settings: MatchSettings,
    dataset: Dataset,
    on_pair: Callable[[PairResult], None] | None = None,
) -> list[PairResult]:
    """Evaluate one matcher on every pair of a dataset (as ``evaluate_pair``)."""
    results = []
    for pair in dataset.pairs:
        result = evaluate_pair(matcher, settings, dataset, pair)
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
