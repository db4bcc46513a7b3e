"""Pure rendering: numpy arrays in, (H, W, 3) uint8 RGB arrays out.

The CLI, the app and the rerun views all call these functions.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from types import MappingProxyType

import cv2
import numpy as np

from .geometry import warp_image
from .prepare import as_rgb, to_grey

INLIER_RGB = (40, 200, 60)
OUTLIER_RGB = (230, 40, 40)
_GAP = 8  # pixels between the two images
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def colormap(values: np.ndarray, low: float = 0.0, high: float = 1.0) -> np.ndarray:
    """(N,) values -> (N, 3) uint8 RGB on the viridis scale between ``low`` and ``high``."""
    scaled = np.clip((np.asarray(values, np.float64) - low) / max(high - low, 1e-12), 0, 1)
    table = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_VIRIDIS)
    return table[np.round(scaled * 255).astype(np.uint8).reshape(-1), 0, ::-1].copy()


def confidence_colors(confidence: np.ndarray) -> np.ndarray:
    return colormap(confidence)


def error_colors(errors: np.ndarray, threshold: float) -> np.ndarray:
    """Green for errors below ``threshold``, red otherwise."""
    good = np.asarray(errors) < threshold
    return np.where(good[:, None], INLIER_RGB, OUTLIER_RGB).astype(np.uint8)


def inlier_colors(inliers: np.ndarray) -> np.ndarray:
    return error_colors(~np.asarray(inliers, bool), 0.5)


def _fit_height(image: np.ndarray, height: int) -> tuple[np.ndarray, float]:
    scale = height / image.shape[0]
    if scale == 1.0:
        return as_rgb(image), 1.0
    size = (max(1, round(image.shape[1] * scale)), height)
    interpolation = cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    return cv2.resize(as_rgb(image), size, interpolation=interpolation), scale


def side_by_side(image0: np.ndarray, image1: np.ndarray, max_height: int = 720):
    """Both images at one display height, image 0 left.

    Returns:
        canvas (H, W, 3) uint8, and for each image the function mapping its
        original-pixel (N, 2) points to canvas points.
    """
    height = min(max(image0.shape[0], image1.shape[0]), max_height)
    left, scale0 = _fit_height(image0, height)
    right, scale1 = _fit_height(image1, height)
    canvas = np.full((height, left.shape[1] + _GAP + right.shape[1], 3), 255, np.uint8)
    canvas[:, : left.shape[1]] = left
    offset = left.shape[1] + _GAP
    canvas[:, offset:] = right

    def place(scale: float, shift: float) -> Callable[[np.ndarray], np.ndarray]:
        return lambda points: (np.asarray(points, np.float64) + 0.5) * scale - 0.5 + [shift, 0.0]

    return canvas, place(scale0, 0.0), place(scale1, offset)


def draw_matches(
    image0: np.ndarray,
    image1: np.ndarray,
    kpts0: np.ndarray,
    kpts1: np.ndarray,
    colors: np.ndarray,
    *,
    max_height: int = 720,
    line_width: int = 1,
    radius: int = 2,
    text: str | None = None,
) -> np.ndarray:
    """Matches as coloured lines between the two images side by side.

    Args:
        kpts0, kpts1: (N, 2) matched points in original pixels.
        colors: (N, 3) uint8 RGB per match; drawn in order, so put the most
            important last.
        text: a caption drawn in the bottom-left corner (e.g. the match count), clear
            of the label a viewer may lay over the top-left one.
    """
    canvas, place0, place1 = side_by_side(image0, image1, max_height)
    points0, points1 = place0(kpts0), place1(kpts1)
    for p0, p1, color in zip(points0, points1, np.asarray(colors).tolist(), strict=True):
        a, b = (round(p0[0]), round(p0[1])), (round(p1[0]), round(p1[1]))
        cv2.line(canvas, a, b, color, line_width, cv2.LINE_AA)
        cv2.circle(canvas, a, radius, color, -1, cv2.LINE_AA)
        cv2.circle(canvas, b, radius, color, -1, cv2.LINE_AA)
    if text:
        put_caption(canvas, text)
    return canvas


def distinct_colors(count: int) -> np.ndarray:
    """(count, 3) uint8 RGB of evenly spaced, saturated hues."""
    hues = np.arange(count, dtype=np.float64) * 180.0 / max(count, 1)
    hsv = np.stack([hues, np.full(count, 230.0), np.full(count, 255.0)], 1)
    return cv2.cvtColor(hsv.astype(np.uint8)[None], cv2.COLOR_HSV2RGB)[0]


def _draw_lines(panel: np.ndarray, lines: np.ndarray, scale: float, colors) -> None:
    """Lines a x + b y + c = 0 (original pixels) drawn across a panel shown at ``scale``."""
    reach = 4 * max(panel.shape[:2]) / scale  # far beyond the panel: cv2 clips
    for (a, b, c), color in zip(lines, colors, strict=True):
        norm = np.hypot(a, b)
        if norm < 1e-12:
            continue
        a, b, c = a / norm, b / norm, c / norm
        foot = np.array([-a * c, -b * c])  # the line's point nearest the origin
        ends = [(foot + sign * reach * np.array([-b, a]) + 0.5) * scale - 0.5 for sign in (-1, 1)]
        points = [(round(float(x)), round(float(y))) for x, y in ends]
        cv2.line(panel, points[0], points[1], color, 1, cv2.LINE_AA)


def draw_epipolar(
    image0: np.ndarray,
    image1: np.ndarray,
    kpts0: np.ndarray,
    kpts1: np.ndarray,
    F: np.ndarray,
    *,
    max_height: int = 720,
    text: str | None = None,
) -> np.ndarray:
    """The pair side by side, each match (N, 2 original pixels, x1^T F x0 = 0) drawn as
    its point in both images and its epipolar line in the other image, one colour per
    match: the lines pass through the partner points when F is right."""
    height = min(max(image0.shape[0], image1.shape[0]), max_height)
    (left, scale0), (right, scale1) = _fit_height(image0, height), _fit_height(image1, height)
    left, right = left.copy(), right.copy()
    kpts0, kpts1 = np.asarray(kpts0, np.float64), np.asarray(kpts1, np.float64)
    colors = distinct_colors(len(kpts0)).tolist()
    ones = np.ones((len(kpts0), 1))
    F = np.asarray(F, np.float64)
    _draw_lines(right, np.hstack([kpts0, ones]) @ F.T, scale1, colors)  # l1 = F x0
    _draw_lines(left, np.hstack([kpts1, ones]) @ F, scale0, colors)  # l0 = F^T x1
    for panel, points, scale in ((left, kpts0, scale0), (right, kpts1, scale1)):
        for (x, y), color in zip((points + 0.5) * scale - 0.5, colors, strict=True):
            cv2.circle(panel, (round(x), round(y)), 5, (0, 0, 0), -1, cv2.LINE_AA)
            cv2.circle(panel, (round(x), round(y)), 4, color, -1, cv2.LINE_AA)
    canvas = np.full((height, left.shape[1] + _GAP + right.shape[1], 3), 255, np.uint8)
    canvas[:, : left.shape[1]] = left
    canvas[:, left.shape[1] + _GAP :] = right
    if text:
        put_caption(canvas, text)
    return canvas


def drawn_subset(count: int, limit: int | None, seed: int = 0) -> np.ndarray:
    """Sorted indices of at most ``limit`` of ``count`` items, drawn uniformly at random with
    a fixed seed (the same subset every time); all of them when ``limit`` is None."""
    if limit is None or count <= limit:
        return np.arange(count)
    return np.sort(np.random.default_rng(seed).choice(count, limit, replace=False))


def draw_keypoints(image: np.ndarray, points: np.ndarray, color=(255, 220, 0), radius: int = 2):
    """Points drawn on a copy of ``image``."""
    canvas = as_rgb(image).copy()
    for x, y in np.asarray(points).reshape(-1, 2):
        cv2.circle(canvas, (round(x), round(y)), radius, color, -1, cv2.LINE_AA)
    return canvas


def put_caption(canvas: np.ndarray, text: str) -> None:
    """``text`` in the bottom-left corner, its size growing with the canvas width past
    900 px, so it stays legible when the page shows the canvas shrunk; draws in place."""
    scale = max(0.6, canvas.shape[1] / 900)
    (_, text_height), _ = cv2.getTextSize(text, _FONT, scale, 1)
    put_label(canvas, text, (8, canvas.shape[0] - text_height - 10), scale)


def put_label(canvas: np.ndarray, text: str, origin: tuple[int, int], scale: float = 0.6) -> None:
    """White text with a dark outline, top-left corner at ``origin``; draws in place."""
    (_, text_height), _ = cv2.getTextSize(text, _FONT, scale, 1)
    position = (origin[0], origin[1] + text_height)
    cv2.putText(canvas, text, position, _FONT, scale, (0, 0, 0), 4, cv2.LINE_AA)
    cv2.putText(canvas, text, position, _FONT, scale, (255, 255, 255), 1, cv2.LINE_AA)


def legend_colorbar(width: int, label: str, low: float = 0.0, high: float = 1.0) -> np.ndarray:
    """A (40, width, 3) strip: the viridis bar from ``low`` to ``high`` with its label
    (drawn at least 320 wide; ``with_legend`` fits it to the canvas)."""
    width = max(width, 320)
    strip = np.full((40, width, 3), 255, np.uint8)
    bar_left, bar_right = 120, width - 60
    bar = colormap(np.linspace(low, high, bar_right - bar_left), low, high)
    strip[8:24, bar_left:bar_right] = bar[None]
    _dark_text(strip, label, (6, 22))
    _dark_text(strip, f"{low:g}", (bar_left, 37))
    _dark_text(strip, f"{high:g}", (bar_right - 24, 37))
    return strip


def legend_swatches(width: int, entries: list[tuple[tuple[int, int, int], str]]) -> np.ndarray:
    """A (28, width, 3) strip of coloured squares with their labels (at least 320 wide)."""
    width = max(width, 320)
    strip = np.full((28, width, 3), 255, np.uint8)
    x = 6
    for color, label in entries:
        cv2.rectangle(strip, (x, 7), (x + 14, 21), color, -1)
        _dark_text(strip, label, (x + 20, 20))
        x += 30 + cv2.getTextSize(label, _FONT, 0.45, 1)[0][0]
    return strip


def with_legend(canvas: np.ndarray, legend: np.ndarray) -> np.ndarray:
    """The canvas with a legend strip appended below."""
    if legend.shape[1] != canvas.shape[1]:
        legend = cv2.resize(
            legend, (canvas.shape[1], legend.shape[0]), interpolation=cv2.INTER_AREA
        )
    return np.vstack([canvas, legend])


def _dark_text(strip: np.ndarray, text: str, position: tuple[int, int]) -> None:
    cv2.putText(strip, text, position, _FONT, 0.45, (20, 20, 20), 1, cv2.LINE_AA)


def certainty_overlay(image: np.ndarray, certainty: np.ndarray, alpha: float = 0.6) -> np.ndarray:
    """A dense matcher's certainty (h, w) in [0, 1] as a viridis heat map over a grey copy
    of ``image`` (certainty is resized to the image)."""
    height, width = image.shape[:2]
    heat = cv2.resize(
        np.asarray(certainty, np.float32), (width, height), interpolation=cv2.INTER_LINEAR
    )
    colours = colormap(heat.reshape(-1)).reshape(height, width, 3)
    return blend(colours, as_rgb(to_grey(image)), alpha)


# Fusion overlays: both inputs are image 0 warped onto image 1's grid and image 1,
# (H1, W1[, 3]) uint8 of the same size.


def blend(warped0: np.ndarray, image1: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """alpha * warped image 0 + (1 - alpha) * image 1."""
    mixed = alpha * as_rgb(warped0).astype(np.float32) + (1 - alpha) * as_rgb(image1)
    return np.clip(np.round(mixed), 0, 255).astype(np.uint8)


def checkerboard(warped0: np.ndarray, image1: np.ndarray, tile: int = 64) -> np.ndarray:
    """Alternating tiles of warped image 0 and image 1."""
    height, width = image1.shape[:2]
    rows, cols = np.indices((height, width)) // max(int(tile), 1)
    pick0 = ((rows + cols) % 2 == 0)[..., None]
    return np.where(pick0, as_rgb(warped0), as_rgb(image1)).astype(np.uint8)


def difference(warped0: np.ndarray, image1: np.ndarray) -> np.ndarray:
    """Absolute grey-level difference, stretched to the full range."""
    grey0, grey1 = to_grey(warped0).astype(np.int16), to_grey(image1).astype(np.int16)
    diff = np.abs(grey0 - grey1).astype(np.float32)
    peak = max(float(diff.max()), 1.0)
    return as_rgb(np.round(diff * (255.0 / peak)).astype(np.uint8))


def false_colour(warped0: np.ndarray, image1: np.ndarray) -> np.ndarray:
    """Warped image 0 in magenta, image 1 in green: aligned structure turns grey/white."""
    g0, g1 = to_grey(warped0), to_grey(image1)
    return np.dstack([g0, g1, g0])


def edge_overlay(warped0: np.ndarray, image1: np.ndarray, color=(255, 0, 255)) -> np.ndarray:
    """Canny edges of warped image 0 drawn over a grey image 1."""
    canvas = as_rgb(to_grey(image1)).copy()
    g0 = to_grey(warped0)
    median = float(np.median(g0[g0 > 0])) if (g0 > 0).any() else 128.0
    edges = cv2.Canny(g0, 0.66 * median, 1.33 * median) > 0
    canvas[edges] = color
    return canvas


FUSION_MODES: Mapping[str, Callable[..., np.ndarray]] = MappingProxyType(
    {
        "blend": blend,
        "checkerboard": checkerboard,
        "difference": difference,
        "false_colour": false_colour,
        "edges": edge_overlay,
    }
)


def fuse(mode: str, warped0: np.ndarray, image1: np.ndarray, **params) -> np.ndarray:
    """One of ``FUSION_MODES`` by name, with its parameters (alpha, tile)."""
    try:
        function = FUSION_MODES[mode]
    except KeyError:
        raise ValueError(
            f"unknown fusion mode {mode!r}; choose one of {list(FUSION_MODES)}"
        ) from None
    return function(warped0, image1, **params)


def warp_onto(image0: np.ndarray, image1: np.ndarray, H_0to1: np.ndarray) -> np.ndarray:
    """Image 0 resampled onto image 1's grid (RGB), black outside image 0."""
    return warp_image(as_rgb(image0), H_0to1, (image1.shape[1], image1.shape[0]))
