"""One pair, end to end: match, fit a model, warp. Shared by the CLI, the app, the
annotation suggestions and the evaluation; knows nothing of any of them."""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from . import render
from .base import Matcher, Progress
from .deformation import NonRigid, register_nonrigid
from .geometry import (
    PLANAR_MODELS,
    EstimatorOptions,
    Geometry,
    fundamental_from_essential,
    rectify_pair,
)
from .imageio import LoadedImage
from .prealign import Prealignment, register
from .prepare import as_rgb
from .reliability import beats_chance, squash_ratio
from .settings import MatchSettings
from .types import Matches


@dataclass(frozen=True, eq=False)
class PairOutcome:
    """Everything known about one matched pair (coordinates in original pixels)."""

    image0: LoadedImage
    image1: LoadedImage
    settings: MatchSettings
    matches: Matches
    geometry: Geometry
    match_seconds: float
    estimate_seconds: float
    prealignment: Prealignment | None = None  # the global pre-alignment's record, when one ran
    device: str = "cpu"  # where the matcher ran

    @property
    def matcher(self) -> str:
        return self.settings.matcher

    @property
    def options(self) -> EstimatorOptions:
        return self.settings.estimator

    @property
    def K0(self) -> np.ndarray | None:
        return self.settings.K0

    @property
    def K1(self) -> np.ndarray | None:
        return self.settings.K1

    @property
    def nonrigid(self) -> bool:
        return self.settings.nonrigid

    @property
    def global_only(self) -> bool:
        """The transform is the global alignment's, with no local matches behind it."""
        found = self.prealignment
        return found is not None and found.global_only and self.geometry.success

    @cached_property
    def registration(self) -> NonRigid | None:
        """The B-spline registration under the matches (``nonrigid`` and a successful
        affine fit only)."""
        if not (self.nonrigid and self.geometry.success and self.geometry.model == "affine"):
            return None
        image0, image1 = self.image0.rgb, self.image1.rgb
        return register_nonrigid(
            self.matches.kpts0,
            self.matches.kpts1,
            (image0.shape[1], image0.shape[0]),
            (image1.shape[1], image1.shape[0]),
            affine=self.geometry,
            estimator=self.options,
        )

    @cached_property
    def chance_inliers(self) -> int:
        """Inliers the same fit finds on these matches paired at random."""
        matches = self.matches
        return self.options.chance_inliers(matches.kpts0, matches.kpts1, self.K0, self.K1)

    @cached_property
    def warped_views(self) -> dict[str, np.ndarray]:
        """Image 0 warped onto image 1 (planar models), or the rectified pair (F, E);
        empty when the fit failed. Full resolution of image 1; computed once per outcome
        (views, overlays and exports share it) and read-only."""
        geometry = self.geometry
        if not geometry.success:
            return {}
        image0, image1 = self.image0.rgb, self.image1.rgb
        if self.registration is not None:
            size1 = (image1.shape[1], image1.shape[0])
            views = {"warped": self.registration.warp_image(as_rgb(image0), size1)}
        elif geometry.model in PLANAR_MODELS:
            views = {"warped": render.warp_onto(image0, image1, geometry.matrix)}
        else:
            F = geometry.matrix
            if geometry.model == "essential":
                F = fundamental_from_essential(F, self.K0, self.K1)
            inliers = geometry.inliers
            rectified = rectify_pair(
                image0, image1, F, self.matches.kpts0[inliers], self.matches.kpts1[inliers]
            )
            if rectified is None:
                return {}
            views = {"rectified0": rectified[0], "rectified1": rectified[1]}
        for image in views.values():
            image.setflags(write=False)
        return views


def match_pair(
    image0: LoadedImage,
    image1: LoadedImage,
    matcher: Matcher,
    settings: MatchSettings,
    progress: Progress | None = None,
) -> PairOutcome:
    """Match two loaded images with ``matcher`` (built for ``settings.matcher``, with its
    run-time options) after the pre-alignment ``settings`` ask for, and fit
    ``settings.estimator``; ``progress(fraction, stage)`` hears from matchers that report
    their stages."""
    start = time.perf_counter()
    prealignment = None
    if settings.prealign == "global":
        matches, prealignment = register(
            matcher, image0.rgb, image1.rgb, settings.estimator, settings.K0, settings.K1, progress
        )
    else:
        matches = matcher.match(image0.rgb, image1.rgb, progress)
    seconds = time.perf_counter() - start
    outcome = _fitted(image0, image1, settings, matches, seconds, prealignment)
    return replace(outcome, device=str(matcher.device))


def reestimate(outcome: PairOutcome, settings: MatchSettings) -> PairOutcome:
    """The same matches under new fit settings (no re-matching: ``settings`` differ from
    the outcome's in the estimator, non-rigid step or cameras only)."""
    before, after = outcome.settings, settings
    if (before.matcher, dict(before.matcher_options), before.prealign) != (
        after.matcher,
        dict(after.matcher_options),
        after.prealign,
    ):
        raise ValueError("the matcher or the pre-alignment changed: match the pair again")
    refitted = _fitted(
        outcome.image0,
        outcome.image1,
        settings,
        outcome.matches,
        outcome.match_seconds,
        outcome.prealignment,
    )
    return replace(refitted, device=outcome.device)


def _fitted(image0, image1, settings, matches, match_seconds, prealignment):
    start = time.perf_counter()
    estimator = settings.estimator
    if prealignment is not None and prealignment.global_only and estimator.model in PLANAR_MODELS:
        # the global similarity is the answer; no match supports it
        geometry = Geometry(
            estimator.model, prealignment.hypotheses[0].matrix, np.zeros(0, bool), True
        )
    else:
        geometry = estimator.fit(
            matches.kpts0, matches.kpts1, matches.confidence, settings.K0, settings.K1
        )
    seconds = time.perf_counter() - start
    return PairOutcome(
        image0, image1, settings, matches, geometry, match_seconds, seconds, prealignment
    )


def chance_warning(geometry: Geometry, chance_inliers: int) -> str | None:
    """The warning for a fit with too few inliers for chance to be ruled out, or None."""
    if beats_chance(geometry, chance_inliers):
        return None
    return (
        f"{geometry.num_inliers} inliers, not clearly more than the {chance_inliers} the same "
        "fit finds on these matches paired at random: treat this transform as unreliable."
    )


def reliability_warning(outcome: PairOutcome) -> str | None:
    """Why a successful fit should not be trusted, or None: too few inliers for chance
    to be ruled out, or a planar warp that squashes image 0 as wrong fits do."""
    geometry = outcome.geometry
    if not geometry.success:
        return None
    warning = chance_warning(geometry, outcome.chance_inliers)
    if warning:
        return warning
    ratio = squash_ratio(geometry, outcome.image0.size)
    if ratio is not None:
        return (
            f"The {geometry.model} stretches image 0 {ratio:.1f} times more in one "
            "direction than in the other, as a wrong fit does: treat it as unreliable."
        )
    return None


def summary_line(outcome: PairOutcome) -> str:
    geometry = outcome.geometry
    fit = (
        f"{geometry.num_inliers} {geometry.model} inliers"
        if geometry.success
        else f"no {geometry.model}: {geometry.reason}"
    )
    if outcome.global_only:
        fit = f"global alignment only, no local matches ({geometry.model} from its similarity)"
    prealigned = f"; {outcome.prealignment.note()}" if outcome.prealignment else ""
    return (
        f"{len(outcome.matches)} matches ({outcome.matcher} on {outcome.device}, "
        f"{outcome.match_seconds:.2f} s per pair), "
        f"{fit} ({outcome.estimate_seconds * 1000:.0f} ms){prealigned}"
    )
