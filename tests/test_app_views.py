"""What the app shows, without a browser."""

import numpy as np
from helpers import write_pair

from app import views
from app.pipeline import match_pair
from matchers import Matches, create_matcher, load_image
from matchers.base import Matcher
from matchers.geometry import EstimatorOptions


def outcome_for(tmp_path, model="affine"):
    path0, path1, _ = write_pair(tmp_path, 400, 300)
    return match_pair(
        load_image(path0),
        load_image(path1),
        create_matcher("sift"),
        "sift",
        EstimatorOptions(model),
    )


def test_info_reports_counts_and_warns_on_barely_determined_fits(tmp_path):
    outcome = outcome_for(tmp_path)
    text = views.info_markdown(outcome)
    assert f"**{len(outcome.matches)} matches**" in text and "affine fit" in text
    assert "unreliable" not in text
    few = match_pair(
        outcome.image0,
        outcome.image1,
        create_matcher("sift", max_matches=5),
        "sift",
        EstimatorOptions("affine"),
    )
    assert "unreliable" in views.info_markdown(few)


def test_views_are_display_sized_rgb(tmp_path):
    outcome = outcome_for(tmp_path)
    warped = views.warped_view(outcome)
    assert warped.shape == (300, 400, 3) and warped.dtype == np.uint8
    for mode in ("blend", "checkerboard", "difference", "false_colour", "edges"):
        assert views.fusion_view(outcome, mode, 0.3, 16).shape == (300, 400, 3)
    both = views.matches_view(outcome, inliers_only=False)
    inliers = views.matches_view(outcome, inliers_only=True)
    assert both.shape == inliers.shape and not np.array_equal(both, inliers)


def test_fundamental_shows_the_rectified_pair_and_no_fusion(tmp_path):
    outcome = outcome_for(tmp_path, "fundamental")
    assert outcome.geometry.success
    assert views.warped_view(outcome).shape[1] > 800  # two images side by side
    assert views.fusion_view(outcome, "blend", 0.5, 64) is None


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
        sparse.image0, sparse.image1, DenseStub(), "dense-stub", EstimatorOptions("affine")
    )
    heat = views.certainty_view(dense)
    assert heat.shape[1] == 400 and heat.shape[0] == 300 + 40  # overlay + colour bar
    left, right = heat[150, 5].astype(int), heat[150, 394].astype(int)
    assert left[2] > left[1] and right[0] > left[0] + 60  # viridis: blue-purple at 0, yellow at 1


def test_nonrigid_warp_follows_an_elastic_deformation():
    import cv2
    from helpers import textured_image
    from PIL import Image

    from app.pipeline import reestimate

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
    options = EstimatorOptions("affine", threshold=5.0)
    affine = match_pair(*loaded, create_matcher("sift"), "sift", options)
    elastic = reestimate(affine, options, nonrigid=True)
    assert elastic.registration.forward is not None
    assert "B-spline fitted to" in views.info_markdown(elastic)

    def error(outcome):
        warped = outcome.warped_views["warped"].astype(float)
        inside = slice(40, -40)
        return np.abs(warped[inside, inside] - image1[inside, inside]).mean()

    print(f"mean abs error: affine {error(affine):.1f}, non-rigid {error(elastic):.1f}")
    assert error(elastic) < 0.6 * error(affine)
