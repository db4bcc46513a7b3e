"""What the app shows, without a browser."""

import dataclasses

import numpy as np
import pytest
from helpers import write_pair

from matchers import Matches, create_matcher, load_image, render, views
from matchers.base import Matcher
from matchers.geometry import EstimatorOptions, stretch, warp_points
from matchers.pipeline import match_pair
from matchers.settings import MatchSettings


def outcome_for(tmp_path, model="affine"):
    path0, path1, _ = write_pair(tmp_path, 400, 300)
    return match_pair(
        load_image(path0),
        load_image(path1),
        create_matcher("sift"),
        MatchSettings("sift", estimator=EstimatorOptions(model)),
    )


def test_info_reports_counts_and_warns_on_fits_chance_explains(tmp_path):
    outcome = outcome_for(tmp_path)
    text = views.info_markdown(outcome)
    assert f"**{len(outcome.matches)} matches**" in text and "affine fit" in text
    assert "unreliable" not in text
    few = match_pair(
        outcome.image0,
        outcome.image1,
        create_matcher("sift", max_matches=5),
        MatchSettings("sift", {"max_matches": 5}, prealign="none"),
    )
    assert "paired at random: treat this transform as unreliable" in views.info_markdown(few)
    shuffled = np.random.default_rng(0).permutation(len(outcome.matches))
    matches = outcome.matches
    scrambled = Matches(matches.kpts0, matches.kpts1[shuffled], matches.confidence)
    noise = reestimate_with(outcome, scrambled)
    assert noise.geometry.success and "paired at random" in views.info_markdown(noise)


def reestimate_with(outcome, matches):
    """The outcome refitted on other matches."""
    geometry = outcome.options.fit(matches.kpts0, matches.kpts1, matches.confidence)
    return dataclasses.replace(outcome, matches=matches, geometry=geometry)


def test_views_are_display_sized_rgb(tmp_path):
    outcome = outcome_for(tmp_path)
    warped = views.warped_view(outcome)
    assert warped.shape == (300, 400, 3) and warped.dtype == np.uint8
    for mode in ("blend", "checkerboard", "difference", "false_colour", "edges"):
        assert views.fusion_view(outcome, mode, 0.3, 16).shape == (300, 400, 3)
    both = views.matches_view(outcome, inliers_only=False)
    inliers = views.matches_view(outcome, inliers_only=True)
    assert both.shape == inliers.shape and not np.array_equal(both, inliers)


def test_fundamental_shows_the_rectified_pair_and_its_epipolar_lines(tmp_path):
    outcome = outcome_for(tmp_path, "fundamental")
    assert outcome.geometry.success
    assert views.warped_view(outcome).shape[1] > 800  # two images side by side
    fusion_label, warp_label = views.result_labels(outcome)
    assert warp_label.startswith("Rectified pair") and "Epipolar lines" in fusion_label
    lines = views.fusion_view(outcome, "blend", 0.5, 64)  # every fusion mode: the lines
    assert lines is not None and lines.shape[1] > 800
    assert np.array_equal(lines, views.fusion_view(outcome, "edges", 0.5, 64))
    plain = render.side_by_side(outcome.image0.rgb, outcome.image1.rgb)[0]
    assert np.abs(lines.astype(int) - plain).max(axis=2).astype(bool).mean() > 0.01
    assert views.result_labels(outcome_for(tmp_path))[1] == "Image 0 warped onto image 1"


def test_epipolar_lines_pass_through_the_partner_points():
    """A pure horizontal shift: F = [t]x, epipolar lines are the rows of the points."""
    image = np.full((100, 200, 3), 40, np.uint8)
    F = np.array([[0, 0, 0], [0, 0, -1], [0, 1, 0]], float)  # x1^T F x0 = y0 - y1
    kpts0 = np.array([[50.0, 30.0]])
    kpts1 = np.array([[120.0, 30.0]])
    canvas = render.draw_epipolar(image, image, kpts0, kpts1, F)
    colour = render.distinct_colors(1)[0]
    on_line = np.abs(canvas[30].astype(int) - colour).sum(axis=1) < 60  # along row 30
    assert on_line[5:195].mean() > 0.9 and on_line[213:403].mean() > 0.9  # in both images
    assert (canvas[60, :200] == 40).all()  # nothing elsewhere


def test_the_3d_view_of_a_planar_pair_says_it_has_no_baseline(tmp_path):
    from app.match_handlers import MatchHandlers
    from matchers.registry import MatcherCache

    outcome = outcome_for(tmp_path, "fundamental")  # a similarity: one plane, no depth
    handlers = MatchHandlers(MatcherCache(), 10_000_000, str(tmp_path), "127.0.0.1")
    with pytest.raises(Exception, match="No usable baseline.*homography explains"):
        handlers.view3d(outcome, 60, None)


class DenseStub(Matcher):
    """A dense matcher stand-in: identity warp with a left-to-right certainty ramp."""

    def _match(self, image0, image1):
        height, width = image0.shape[:2]
        ys, xs = np.mgrid[0:height:8, 0:width:8]
        points = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float32)
        certainty = np.tile(np.linspace(0, 1, width, dtype=np.float32), (height, 1))
        warp = np.dstack(np.meshgrid(np.arange(width), np.arange(height))).astype(np.float32)
        return Matches(points, points, np.ones(len(points)), warp=warp, certainty=certainty)


def test_certainty_view_only_for_dense_matchers(tmp_path):
    sparse = outcome_for(tmp_path)
    assert views.certainty_view(sparse) is None
    dense = match_pair(
        sparse.image0, sparse.image1, DenseStub(), MatchSettings("sift", prealign="none")
    )
    heat = views.certainty_view(dense)
    assert heat.shape[1] == 400 and heat.shape[0] == 300 + 40  # overlay + colour bar
    left, right = heat[150, 5].astype(int), heat[150, 394].astype(int)
    assert left[2] > left[1] and right[0] > left[0] + 60  # viridis: blue-purple at 0, yellow at 1


def test_nonrigid_warp_follows_an_elastic_deformation():
    import cv2
    from helpers import textured_image
    from PIL import Image

    from matchers.pipeline import reestimate

    image0 = textured_image(360, 480, seed=8)
    ys, xs = np.mgrid[0:360, 0:480].astype(np.float32)
    # image 1 samples image 0 along a smooth, clearly non-affine displacement
    map_x = xs + 7 * np.sin(ys / 50)
    map_y = ys + 6 * np.cos(xs / 70)
    image1 = cv2.remap(image0, map_x, map_y, cv2.INTER_LINEAR)
    loaded = []
    for index, image in enumerate((image0, image1)):
        buffer = __import__("io").BytesIO()
        Image.fromarray(image).save(buffer, format="PNG")
        loaded.append(load_image(buffer.getvalue(), name=f"elastic{index}.png"))
    settings = MatchSettings("sift", estimator=EstimatorOptions("affine", threshold=5.0))
    affine = match_pair(*loaded, create_matcher("sift"), settings)
    elastic = reestimate(affine, dataclasses.replace(settings, nonrigid=True))
    assert elastic.registration.forward is not None
    assert "B-spline fitted to" in views.info_markdown(elastic)

    def error(outcome):
        warped = outcome.warped_views["warped"].astype(float)
        inside = slice(40, -40)
        return np.abs(warped[inside, inside] - image1[inside, inside]).mean()

    print(f"mean abs error: affine {error(affine):.1f}, non-rigid {error(elastic):.1f}")
    assert error(elastic) < 0.6 * error(affine)


def test_info_warns_when_a_fit_squashes_the_image(tmp_path):
    outcome = outcome_for(tmp_path)
    assert "stretches" not in views.info_markdown(outcome)
    squashed = np.diag([4.0, 0.5, 1.0])
    geometry = dataclasses.replace(outcome.geometry, matrix=squashed)
    text = views.info_markdown(dataclasses.replace(outcome, geometry=geometry))
    assert "stretches image 0 8.0 times" in text


def test_stretch_of_known_warps():
    assert stretch(np.diag([2.0, 2.0, 1.0]), (3.0, 4.0)) == pytest.approx(1.0)
    assert stretch(np.diag([4.0, 1.0, 1.0]), (0.0, 0.0)) == pytest.approx(4.0)
    assert stretch(np.array([[1.0, 2.0, 0.0], [2.0, 4.0, 0.0], [0.0, 0.0, 1.0]]), (1, 1)) == np.inf
    # a homography's Jacobian depends on the point: finite differences agree
    H = np.array([[1.0, 0.1, 5.0], [0.05, 0.9, -3.0], [1e-3, 2e-3, 1.0]])
    point, eps = np.array([40.0, 70.0]), 1e-4
    columns = [
        (warp_points((point + d)[None], H) - warp_points((point - d)[None], H))[0] / (2 * eps)
        for d in (np.array([eps, 0.0]), np.array([0.0, eps]))
    ]
    singular = np.linalg.svd(np.stack(columns, axis=1), compute_uv=False)
    assert stretch(H, tuple(point)) == pytest.approx(singular[0] / singular[1], rel=1e-5)


def test_the_matches_view_draws_a_subset_and_the_export_all(tmp_path, monkeypatch):
    outcome = outcome_for(tmp_path)
    count = len(outcome.matches)
    assert count > 30
    monkeypatch.setattr(views, "MATCHES_DRAWN", 20)
    drawn = views.matches_view(outcome, inliers_only=False)
    full = views.render_matches(outcome, max_height=views.MATCHES_MAX_HEIGHT)
    assert drawn.shape == full.shape and not np.array_equal(drawn, full)
    few = views.render_matches(outcome, max_height=views.MATCHES_MAX_HEIGHT, max_lines=count)
    assert np.array_equal(few, full)  # nothing left out when the limit is not reached


def test_summary_gives_the_transform_in_words_and_status_says_what_next(tmp_path):
    outcome = outcome_for(tmp_path)
    text = views.info_markdown(outcome)
    angle = float(text.split("rotation ")[1].split("°")[0])
    assert angle == pytest.approx(8.0, abs=1.0)  # write_pair turns by 8° and scales by 0.95
    assert "scale 0.9" in text and "translation (" in text
    assert views.status_text(outcome).startswith("✓") and "re-fits at once" in views.status_text(
        outcome
    )
    failed = dataclasses.replace(
        outcome, geometry=dataclasses.replace(outcome.geometry, success=False, reason="too few")
    )
    assert "Try" in views.status_text(failed)
    fundamental = outcome_for(tmp_path, "fundamental")
    assert "epipolar geometry" in views.info_markdown(fundamental)
