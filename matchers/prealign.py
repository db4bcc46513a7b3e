"""Registration in two stages: a global alignment, then matching on the pre-aligned pair,
then a verification that picks the answer without ground truth.

Stage 1 (``global_align``) proposes similarities from image 0 to image 1 over any rotation
and a scale of 0.5-2. Stage 2 warps image 0 into image 1's frame under a hypothesis, runs the
matcher there and maps the matches back to image 0's original pixels (``unwarp_matches``, the
one place that does). Stage 3 keeps a candidate only when its fit beats chance
(``reliability``), and trusts it at once when the fit also lands near the hypothesis it was
matched under: two independent estimates that agree. A planar fit must also line the images
up about as well as the best hypothesis does (``warp_score``, the same modality-robust
measure for both): a fit that beats chance by a few inliers on a wrong matching does not. The
candidates are tried in the order "best hypothesis, then no pre-alignment, then the other
hypotheses", and the search stops at the first trusted one, so a pair the global alignment
gets right costs one matching.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from .base import Matcher, Progress
from .geometry import PLANAR_MODELS, EstimatorOptions, Geometry, warp_image, warp_points
from .global_align import AlignmentHypothesis, global_alignment
from .metrics import corner_error
from .prepare import to_grey
from .reliability import beats_chance, squash_ratio
from .types import Matches
from .warp_score import warp_score

HYPOTHESES = 3  # global hypotheses proposed; each is matched only while none is trusted
AGREE_PX = 10.0  # a fit within this of its hypothesis (mean corner distance) agrees with it
IDENTITY_PX = 2.0  # a hypothesis this close to the identity is matched as the plain pair
# When no matching is kept, the best hypothesis is shown ("global alignment only"), called
# confident when its score is at least CONFIDENT_SCORE and CONFIDENT_RATIO times the
# runner-up's, else shown as a best guess.
# On the validation pairs, right alignments score 0.18-0.64 with a ratio of at least 1.25;
# image 0 of one pair against image 1 of another scores 0.07-0.25 with a median ratio of 1.08.
CONFIDENT_SCORE = 0.15
CONFIDENT_RATIO = 1.2
# A planar fit whose warp scores more than SCORE_MARGIN, or SCORE_FRACTION of the best
# hypothesis's score if that is more, below the best hypothesis's lines the images up worse
# than the global alignment. The hypothesis maximises the score, so even a right fit scores a
# little under it: within 0.03 on the validation pairs (SRIF 41-60) and synthetic
# visible/thermal pairs, where wrong fits that beat chance score 0.1-0.3 below it; up to a
# tenth under it on fine texture under an elastic deformation. Both chosen on those pairs.
SCORE_MARGIN = 0.04
SCORE_FRACTION = 0.15
# Below this best score the global alignment is no better than unrelated images score (see
# AlignmentHypothesis.score), and it is not shown as a guess.
GUESS_SCORE = 0.1


@dataclass(frozen=True, eq=False)
class Candidate:
    """One matching of the pair.

    Attributes:
        label: what was matched, in words.
        hypothesis: the similarity image 0 was warped by before matching (None: not warped).
        matches: in original pixels of both images.
        geometry: the fit of those matches.
        chance_inliers: inliers of the same fit on the matches paired at random.
        agreement_px: mean corner distance between the fit and the hypothesis (inf when
            there is none or the fit failed).
        squashed: the fit stretches image 0 unevenly, as wrong fits do.
        warp_score: ``warp_score`` of the planar fit (None: no planar fit to score).
        reference_score: the best hypothesis's ``warp_score`` (None: nothing to compare).
    """

    label: str
    hypothesis: AlignmentHypothesis | None
    matches: Matches
    geometry: Geometry
    chance_inliers: int
    agreement_px: float
    squashed: bool
    warp_score: float | None = None
    reference_score: float | None = None

    @property
    def rejection(self) -> str | None:
        """Why the fit is not kept, in words, or None when it is verified."""
        if not self.geometry.success or self.geometry.num_inliers == 0:
            return "no fit"
        if not beats_chance(self.geometry, self.chance_inliers):
            return f"{self.geometry.num_inliers} inliers, {self.chance_inliers} by chance"
        if self.squashed:
            return "its warp squashes image 0"
        if (
            self.agreement_px > AGREE_PX
            and self.warp_score is not None
            and self.reference_score is not None
            and self.warp_score
            < self.reference_score - max(SCORE_MARGIN, SCORE_FRACTION * self.reference_score)
        ):
            return (
                f"its warp lines the images up worse than the global alignment (score "
                f"{self.warp_score:.2f} against {self.reference_score:.2f})"
            )
        return None

    @property
    def verified(self) -> bool:
        """The fit beats chance, does not squash image 0, and agrees with its hypothesis or
        lines the images up about as well as the best hypothesis."""
        return self.rejection is None

    @property
    def trusted(self) -> bool:
        """Verified, and either near its hypothesis or lining the images up at least as
        well as it (an affine or perspective pair that a similarity only approximates)."""
        return self.verified and (self.agreement_px <= AGREE_PX or self.outscores_reference)

    @property
    def outscores_reference(self) -> bool:
        return (
            self.warp_score is not None
            and self.reference_score is not None
            and self.warp_score >= self.reference_score
        )


@dataclass(frozen=True, eq=False)
class Prealignment:
    """What the two-stage registration did and why.

    Attributes:
        hypotheses: stage 1's proposals, best first.
        candidates: the matchings run, in order.
        chosen: index of the candidate whose matches are kept: the verified one, else the
            plain pair's (None with ``global_only``).
        global_only: no matching was kept, the model is planar and the best hypothesis
            scores at least GUESS_SCORE: its similarity is the answer, with no local matches
            (on the validation pairs it lands within 10 px four times in five where the
            plain pair's unkept fit does almost never).
        seconds: stage 1's time.
        confident: the best hypothesis stands out (``confident_alignment``).
    """

    hypotheses: tuple[AlignmentHypothesis, ...]
    candidates: tuple[Candidate, ...]
    chosen: int | None
    global_only: bool
    seconds: float
    confident: bool = False

    def note(self) -> str:
        """Which candidate won and why, in one sentence."""
        if self.global_only:
            best = self.hypotheses[0]
            found = (
                f"rotation {best.angle_deg:.1f}°, scale {best.scale:.2f} (orientation score "
                f"{best.score:.2f})"
            )
            if self.confident:
                return (
                    f"global alignment only, no local matches: {found}; no matching was "
                    f"kept ({self._rejections()})"
                )
            runner_up = self.hypotheses[1].score if len(self.hypotheses) > 1 else 0.0
            return (
                f"no matching was kept and the global alignment is not confident: shown is "
                f"its best guess, {found}, runner-up score {runner_up:.2f}; check it in the "
                "fusion view, or try another matcher, a higher matching resolution, or place "
                f"a few landmarks in the Annotate tab ({self._rejections()})"
            )
        chosen = self.candidates[self.chosen]
        if not chosen.verified:
            return (
                f"no matching was kept (the matches shown are those without pre-alignment; "
                f"{self._rejections()}): try another matcher, a higher matching resolution, "
                "or place a few landmarks in the Annotate tab"
            )
        if chosen.trusted and chosen.agreement_px <= AGREE_PX:
            why = f"its fit agrees with the global alignment within {chosen.agreement_px:.1f} px"
        elif chosen.trusted:
            why = (
                f"its fit lines the images up better than the global alignment (score "
                f"{chosen.warp_score:.2f} against {chosen.reference_score:.2f})"
            )
        else:
            why = "its fit beats chance with the most inliers"
            if chosen.warp_score is not None and chosen.reference_score is not None:
                why += " and lines the images up about as well as the global alignment"
        tried = len(self.candidates)
        return f"matched {chosen.label}: {why} ({tried} matching{'s' * (tried > 1)} tried)"

    def _rejections(self) -> str:
        return "; ".join(f"{c.label}: {c.rejection}" for c in self.candidates)


def confident_alignment(hypotheses: tuple[AlignmentHypothesis, ...]) -> bool:
    """Whether the best hypothesis stands out: scored well and clearly above the second."""
    if not hypotheses or hypotheses[0].score < CONFIDENT_SCORE:
        return False
    runner_up = hypotheses[1].score if len(hypotheses) > 1 else 0.0
    return hypotheses[0].score >= CONFIDENT_RATIO * max(runner_up, 0.0)


def unwarp_matches(matches: Matches, H_0to1: np.ndarray, size0: tuple[int, int]) -> Matches:
    """Matches found on image 0 warped by ``H_0to1`` -> matches in image 0's original pixels,
    those falling outside image 0 dropped (a dense warp does not survive the mapping)."""
    kpts0 = warp_points(matches.kpts0, np.linalg.inv(H_0to1))
    width, height = size0
    inside = (
        (kpts0[:, 0] >= -0.5)
        & (kpts0[:, 0] <= width - 0.5)
        & (kpts0[:, 1] >= -0.5)
        & (kpts0[:, 1] <= height - 0.5)
    )
    return Matches(kpts0[inside], matches.kpts1[inside], matches.confidence[inside])


def _order(hypotheses, size0):
    """Hypotheses to match, in order: the best, the plain pair (None), the others; a
    hypothesis near the identity stands in for the plain pair."""
    identity = np.eye(3)
    near = [corner_error(h.matrix, identity, *size0) <= IDENTITY_PX for h in hypotheses]
    if hypotheses and near[0]:
        return [None, *(h for h, n in zip(hypotheses[1:], near[1:], strict=True) if not n)]
    rest = [h for h, n in zip(hypotheses[1:], near[1:], strict=True) if not n]
    return [*hypotheses[:1], None, *rest]


def register(
    matcher: Matcher,
    image0: np.ndarray,
    image1: np.ndarray,
    estimator: EstimatorOptions,
    K0: np.ndarray | None = None,
    K1: np.ndarray | None = None,
    progress: Progress | None = None,
) -> tuple[Matches, Prealignment]:
    """The two-stage registration of (H0, W0[, 3]) uint8 image 0 (moving) onto image 1
    (fixed): the kept matches in original pixels and what was done."""
    size0 = (image0.shape[1], image0.shape[0])
    start = time.perf_counter()
    grey0, grey1 = (to_grey(image).astype(np.float32) / 255.0 for image in (image0, image1))
    hypotheses = tuple(global_alignment(grey0, grey1, HYPOTHESES))
    seconds = time.perf_counter() - start
    planar = estimator.model in PLANAR_MODELS
    reference = warp_score(grey0, grey1, hypotheses[0].matrix) if hypotheses and planar else None
    order = _order(hypotheses, size0)
    candidates: list[Candidate] = []
    for index, hypothesis in enumerate(order):

        def report(fraction, stage, index=index):
            progress((index + fraction) / len(order), stage)

        if progress:
            report(0.0, f"matching {index + 1} of at most {len(order)}")
        candidate = _match(
            matcher,
            (image0, image1),
            hypothesis,
            estimator,
            (K0, K1),
            report if progress else None,
        )
        if reference is not None and candidate.geometry.success:
            fit_score = warp_score(grey0, grey1, candidate.geometry.matrix)
            candidate = replace(candidate, warp_score=fit_score, reference_score=reference)
        candidates.append(candidate)
        if candidate.trusted or (hypothesis is None and candidate.verified):
            break
    verified = [i for i, c in enumerate(candidates) if c.verified]
    if verified:
        chosen = max(
            verified, key=lambda i: (candidates[i].trusted, candidates[i].geometry.num_inliers)
        )
        found = Prealignment(hypotheses, tuple(candidates), chosen, False, seconds)
        return candidates[chosen].matches, found
    guess = planar and bool(hypotheses) and hypotheses[0].score >= GUESS_SCORE
    plain = next((i for i, h in enumerate(order) if h is None), None)
    found = Prealignment(
        hypotheses,
        tuple(candidates),
        None if guess else plain,
        guess,
        seconds,
        confident_alignment(hypotheses),
    )
    if guess:
        return Matches.empty(), found
    return candidates[plain].matches, found


def _match(matcher, images, hypothesis, estimator, cameras, progress):
    image0, image1 = images
    K0, K1 = cameras
    size0, size1 = (image0.shape[1], image0.shape[0]), (image1.shape[1], image1.shape[0])
    if hypothesis is None:
        matches = matcher.match(image0, image1, progress)
        label = "without pre-alignment"
    else:
        warped = warp_image(image0, hypothesis.matrix, size1)
        matches = unwarp_matches(matcher.match(warped, image1, progress), hypothesis.matrix, size0)
        label = (
            f"after the global alignment (rotation {hypothesis.angle_deg:.1f}°, "
            f"scale {hypothesis.scale:.2f})"
        )
    geometry = estimator.fit(matches.kpts0, matches.kpts1, matches.confidence, K0, K1)
    chance = (
        estimator.chance_inliers(matches.kpts0, matches.kpts1, K0, K1) if geometry.success else 0
    )
    squashed = squash_ratio(geometry, size0) is not None
    agreement = float("inf")
    if hypothesis is not None and geometry.success and geometry.model in PLANAR_MODELS:
        agreement = corner_error(geometry.matrix, hypothesis.matrix, *size0)
    return Candidate(label, hypothesis, matches, geometry, chance, agreement, squashed)
