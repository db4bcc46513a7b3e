"""Global alignment (matchers/global_align.py) on synthetic cross-modal pairs of a real image.

Image 1 is image 0 (a satellite photo from assets/examples, else graf1 from
../shared/fixtures) with its intensities remapped (inverted, folded, or through a sine: not
monotone), warped by a known similarity about its centre onto a canvas of its own size, with
Gaussian noise.
"""

from pathlib import Path

import cv2
import numpy as np
import pytest

from matchers.global_align import DISTINCT_PX, AlignmentHypothesis, global_alignment
from matchers.metrics import corner_error

ROOT = Path(__file__).resolve().parents[1]
IMAGES = (  # the first that exists is image 0
    ROOT / "assets" / "examples" / "thermal_vis_1.jpg",
    ROOT.parent / "shared" / "fixtures" / "reference" / "graf1_gray_320x256.png",
)
MODALITIES = {
    "inverted": lambda grey: 1.0 - grey,
    "folded": lambda grey: np.abs(2.0 * grey - 1.0),
    "sine": lambda grey: 0.5 + 0.5 * np.sin(6.0 * grey),
}
NOISE = 0.05  # standard deviation of the noise added to image 1


@pytest.fixture(scope="module")
def grey0() -> np.ndarray:
    path = next((path for path in IMAGES if path.exists()), None)
    if path is None:
        pytest.skip(f"none of {[str(path) for path in IMAGES]} found")
    return cv2.imread(str(path), cv2.IMREAD_GRAYSCALE).astype(np.float32) / 255.0


def similarity(angle_deg: float, scale: float, shift, shape) -> np.ndarray:
    """3x3 similarity about the centre of an image of ``shape``, then shifted."""
    centre = np.array([shape[1] - 1, shape[0] - 1]) / 2
    c, s = np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))
    H = np.eye(3)
    H[:2, :2] = scale * np.array([[c, -s], [s, c]])
    H[:2, 2] = centre + np.asarray(shift, float) - H[:2, :2] @ centre
    return H


def make_image1(grey0, H, modality: str, size=None, seed: int = 0) -> np.ndarray:
    """Image 0 remapped by ``modality``, warped by ``H`` onto a (W, H) ``size`` canvas, noisy."""
    size = size or (grey0.shape[1], grey0.shape[0])
    warped = cv2.warpAffine(MODALITIES[modality](grey0), H[:2], size, flags=cv2.INTER_LINEAR)
    noise = np.random.default_rng(seed).normal(0.0, NOISE, warped.shape)
    return np.clip(warped + noise, 0.0, 1.0).astype(np.float32)


@pytest.mark.parametrize(
    ("angle", "scale", "shift", "modality"),
    [
        (0.0, 1.0, (6, -4), "inverted"),
        (100.0, 0.6, (25, 12), "folded"),  # image 0 whole on a black canvas
        (-170.0, 1.8, (-10, 8), "sine"),  # image 1 a crop of image 0, no fill
        (-60.0, 0.75, (30, -20), "inverted"),
    ],
)
def test_recovers_a_known_similarity(grey0, angle, scale, shift, modality):
    H = similarity(angle, scale, shift, grey0.shape)
    best = global_alignment(grey0, make_image1(grey0, H, modality))[0]
    assert corner_error(best.matrix, H, grey0.shape[1], grey0.shape[0]) < 2.0
    assert best.angle_deg == pytest.approx(angle, abs=1.0)
    assert best.scale == pytest.approx(scale, rel=0.02)


def test_images_of_different_sizes(grey0):
    """Image 0 at half resolution: the search is seeded by the area ratio (scale 2 x 1.1)."""
    small0 = cv2.resize(grey0, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    H = similarity(30.0, 1.1, (0, 0), grey0.shape)
    down = np.array([[0.5, 0, -0.25], [0, 0.5, -0.25], [0, 0, 1]])  # full -> half-res pixels
    H_small = H @ np.linalg.inv(down)
    best = global_alignment(small0, make_image1(grey0, H, "folded"))[0]
    assert corner_error(best.matrix, H_small, small0.shape[1], small0.shape[0]) < 2.0


def test_hypotheses_come_sorted_and_distinct(grey0):
    H = similarity(40.0, 1.2, (0, 0), grey0.shape)
    found = global_alignment(grey0, make_image1(grey0, H, "sine"), k=3)
    assert len(found) == 3
    assert all(isinstance(h, AlignmentHypothesis) for h in found)
    assert all(h.matrix.shape == (3, 3) and h.matrix.dtype == np.float64 for h in found)
    scores = [h.score for h in found]
    assert scores == sorted(scores, reverse=True)
    width, height = grey0.shape[1], grey0.shape[0]
    for i, a in enumerate(found):
        for b in found[i + 1 :]:
            assert corner_error(a.matrix, b.matrix, width, height) > DISTINCT_PX


def test_noise_scores_clearly_lower_than_a_real_pair(grey0):
    rng = np.random.default_rng(1)
    H = similarity(-25.0, 0.9, (10, 5), grey0.shape)
    real = global_alignment(grey0, make_image1(grey0, H, "inverted"), k=1)[0].score
    noise0, noise1 = (rng.random(grey0.shape, dtype=np.float32) for _ in range(2))
    noise = global_alignment(noise0, noise1, k=1)[0].score
    photo_vs_noise = global_alignment(grey0, noise1, k=1)[0].score
    assert real > 0.3
    assert max(noise, photo_vs_noise) < 0.1
    assert real > 3 * max(noise, photo_vs_noise)


def test_rejects_colour_images(grey0):
    with pytest.raises(ValueError, match="2-D"):
        global_alignment(np.dstack([grey0] * 3), grey0)
