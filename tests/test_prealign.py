"""The two-stage registration: global alignment, matching on the pre-aligned pair, and the
verification that picks the answer."""

import dataclasses
import io
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import textured_image
from PIL import Image

from matchers import Matches, create_matcher, load_image, views
from matchers import prealign as prealign_module
from matchers.base import Matcher
from matchers.geometry import EstimatorOptions, warp_image, warp_points
from matchers.global_align import AlignmentHypothesis
from matchers.metrics import corner_error
from matchers.pipeline import match_pair
from matchers.prealign import unwarp_matches
from matchers.settings import MatchSettings

FIXTURE = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "reference"


def similarity(angle_deg, scale, tx, ty):
    angle = np.radians(angle_deg)
    c, s = scale * np.cos(angle), scale * np.sin(angle)
    return np.array([[c, -s, tx], [s, c, ty], [0, 0, 1.0]])


def loaded(image, name):
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    return load_image(buffer.getvalue(), name=name)


def turned_pair(angle_deg=120.0, scale=1.1, modality=True):
    """A textured image 0 and image 1 = image 0 under a large similarity, its grey levels
    inverted (another modality); returns the loaded pair and H_0to1."""
    image0 = textured_image(300, 400, seed=3)
    centre = np.array([[1, 0, -200], [0, 1, -150], [0, 0, 1.0]])
    H = np.linalg.inv(centre) @ similarity(angle_deg, scale, 0, 0) @ centre
    image1 = warp_image(image0, H, (400, 300))
    if modality:
        image1 = 255 - image1
    return loaded(image0, "a.png"), loaded(image1, "b.png"), H


def test_unwarp_matches_maps_back_and_drops_what_falls_outside():
    H = similarity(30, 1.5, 40, -10)
    points0 = np.array([[10.0, 20.0], [99.0, 49.0], [150.0, 20.0]])  # the last is outside
    found = Matches(warp_points(points0, H), np.zeros((3, 2)), np.ones(3))
    back = unwarp_matches(found, H, (100, 50))
    np.testing.assert_allclose(back.kpts0, points0[:2], atol=1e-4)
    assert len(back) == 2


def test_a_large_rotation_registers_where_the_plain_matcher_fails():
    image0, image1, H = turned_pair()
    matcher = create_matcher("eloftr-tiny")
    plain = match_pair(image0, image1, matcher, MatchSettings(prealign="none"))
    staged = match_pair(image0, image1, matcher, MatchSettings())
    error = corner_error(staged.geometry.matrix, H, image0.width, image0.height)
    plain_error = corner_error(plain.geometry.matrix, H, image0.width, image0.height)
    print(f"corner error: plain {plain_error:.1f} px, two-stage {error:.1f} px")
    assert error < 3.0 < plain_error
    chosen = staged.prealignment.candidates[staged.prealignment.chosen]
    assert chosen.hypothesis is not None and chosen.trusted
    assert "agrees with the global alignment" in views.info_markdown(staged)


def identity_hypothesis(grey0, grey1, k):
    """Stage 1 finding the identity."""
    return [AlignmentHypothesis(np.eye(3), 0.3, 0.0, 1.0)]


@pytest.mark.parametrize("matcher", ["sift", "matchanything-eloftr"])
def test_an_identity_hypothesis_gives_the_plain_matchers_result(monkeypatch, tmp_path, matcher):
    """The plain pair is matched once, as without the switch; its result is the outcome when
    it is kept (SIFT here), and the identity when it is not (the random-weight fixture)."""
    if matcher == "matchanything-eloftr":
        if not (FIXTURE / "eloftr_random.ckpt").exists():
            pytest.skip("reference fixtures absent")
        built = create_matcher(matcher, weights=str(FIXTURE / "eloftr_random.ckpt"))
    else:
        built = create_matcher(matcher)
    monkeypatch.setattr(prealign_module, "global_alignment", identity_hypothesis)
    image0, image1, _ = turned_pair(angle_deg=8.0, scale=1.0, modality=False)
    settings = MatchSettings(matcher, estimator=EstimatorOptions("homography"))
    plain = match_pair(image0, image1, built, dataclasses.replace(settings, prealign="none"))
    staged = match_pair(image0, image1, built, settings)
    (only,) = staged.prealignment.candidates
    assert only.hypothesis is None
    np.testing.assert_array_equal(only.matches.kpts0, plain.matches.kpts0)
    np.testing.assert_array_equal(only.matches.kpts1, plain.matches.kpts1)
    np.testing.assert_array_equal(only.geometry.matrix, plain.geometry.matrix)
    if only.verified:
        np.testing.assert_array_equal(staged.matches.kpts0, plain.matches.kpts0)
        np.testing.assert_array_equal(staged.geometry.matrix, plain.geometry.matrix)
    else:
        assert staged.global_only and len(staged.matches) == 0
        np.testing.assert_array_equal(staged.geometry.matrix, np.eye(3))
    assert only.verified == (matcher == "sift")


class NoMatches(Matcher):
    def _match(self, image0, image1):
        return Matches.empty()


def test_global_alignment_only_when_no_matching_verifies():
    image0, image1, H = turned_pair(angle_deg=-70.0, scale=0.9)
    outcome = match_pair(image0, image1, NoMatches(), MatchSettings("sift"))
    assert outcome.global_only and len(outcome.matches) == 0
    assert corner_error(outcome.geometry.matrix, H, image0.width, image0.height) < 5.0
    assert "Global alignment only, no local matches" in views.info_markdown(outcome)
    assert views.warped_view(outcome) is not None


def rings(shape, centre):
    """Concentric rings: any rotation about their centre lines them up equally well."""
    ys, xs = np.mgrid[0 : shape[0], 0 : shape[1]]
    radius = np.hypot(xs - centre[0], ys - centre[1])
    return (127 + 100 * np.cos(radius / 6.0)).astype(np.uint8)


def test_an_ambiguous_alignment_is_shown_as_a_best_guess():
    image0 = loaded(rings((240, 320), (160, 120)), "r0.png")
    image1 = loaded(255 - rings((240, 320), (175, 110)), "r1.png")
    outcome = match_pair(image0, image1, NoMatches(), MatchSettings("sift"))
    assert outcome.global_only and not outcome.prealignment.confident
    assert "not confident: shown is its best guess" in outcome.prealignment.note()
    assert "try another matcher" in outcome.prealignment.note()
    assert "Not registered with confidence" in views.info_markdown(outcome)
    centre = warp_points(np.array([[160.0, 120.0]]), outcome.geometry.matrix)
    np.testing.assert_allclose(centre, [[175.0, 110.0]], atol=2.0)


def test_unrelated_images_show_no_guess_and_say_what_to_try():
    rng = np.random.default_rng(0)
    noise0 = cv2.GaussianBlur(rng.integers(0, 255, (240, 320), np.uint8), (0, 0), 1.0)
    noise1 = cv2.GaussianBlur(rng.integers(0, 255, (240, 320), np.uint8), (0, 0), 1.0)
    pair = loaded(noise0, "n0.png"), loaded(noise1, "n1.png")
    for model in ("affine", "fundamental"):
        settings = MatchSettings("sift", estimator=EstimatorOptions(model))
        outcome = match_pair(*pair, NoMatches(), settings)
        assert not outcome.global_only and outcome.prealignment.chosen is not None
        assert "no matching was kept" in outcome.prealignment.note()
        assert "try another matcher" in outcome.prealignment.note()


class ShiftedMatches(Matcher):
    """A matcher that is consistently wrong: a grid of matches all shifted 40 px, which beats
    chance by far."""

    def _match(self, image0, image1):
        xs, ys = np.meshgrid(np.arange(20, image0.shape[1] - 60, 20.0), np.arange(20, 280, 20.0))
        kpts0 = np.stack([xs.ravel(), ys.ravel()], 1)
        return Matches(kpts0, kpts0 + [40.0, 0.0], np.ones(len(kpts0)))


def test_a_fit_that_beats_chance_but_misaligns_the_images_is_rejected():
    image0, image1, H = turned_pair(angle_deg=-70.0, scale=0.9)
    outcome = match_pair(image0, image1, ShiftedMatches(), MatchSettings("sift"))
    found = outcome.prealignment
    assert all(c.geometry.num_inliers > 3 * max(c.chance_inliers, 1) for c in found.candidates)
    assert not any(c.verified for c in found.candidates)
    assert all("lines the images up worse" in c.rejection for c in found.candidates)
    assert outcome.global_only
    assert corner_error(outcome.geometry.matrix, H, image0.width, image0.height) < 5.0
