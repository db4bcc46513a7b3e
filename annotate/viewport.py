"""Pure rendering for the Annotate tab: a zoomable view of one image with numbered
landmark markers, the mapping of a click in that view back to image pixels, and the
live overlay of the landmarks' fit.

A view shows the integer-aligned crop ``[left, left + width) x [top, top + height)`` of
the original image resized by (sx, sy); a view pixel u has its centre at original
x = left + (u + 0.5) / sx - 0.5 (OpenCV's resize convention), so markers and clicks
use the same two formulas.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from matchers.geometry import warp_image
from matchers.prepare import as_rgb
from matchers.render import blend

VIEW_SIZE = 640  # longest edge of a view, display pixels
PICK_RADIUS = 10  # display pixels: a click this close to a marker selects it

COLOURS = {
    "landmark": (40, 200, 255),
    "outlier": (255, 60, 60),
    "selected": (255, 230, 0),
    "pending": (0, 255, 200),
    "prediction": (255, 0, 255),
    "suggestion": (90, 255, 90),
}


@dataclass(frozen=True)
class Viewport:
    left: int
    top: int
    width: int  # crop size in original pixels
    height: int
    sx: float  # display pixels per original pixel
    sy: float

    @classmethod
    def around(cls, image_size: tuple[int, int], zoom: float, centre) -> Viewport:
        """The crop of ``image_size`` (W, H) magnified ``zoom`` times around ``centre``
        (x, y), kept inside the image, scaled to fit VIEW_SIZE."""
        width, height = image_size
        crop_w = max(1, min(width, round(width / zoom)))
        crop_h = max(1, min(height, round(height / zoom)))
        cx, cy = centre if centre is not None else (width / 2, height / 2)
        left = int(np.clip(round(cx - crop_w / 2), 0, width - crop_w))
        top = int(np.clip(round(cy - crop_h / 2), 0, height - crop_h))
        scale = VIEW_SIZE / max(width, height) * zoom
        display_w, display_h = max(1, round(crop_w * scale)), max(1, round(crop_h * scale))
        return cls(left, top, crop_w, crop_h, display_w / crop_w, display_h / crop_h)

    @property
    def display_size(self) -> tuple[int, int]:
        return round(self.width * self.sx), round(self.height * self.sy)

    def to_image(self, u: float, v: float) -> tuple[float, float]:
        """Original-pixel (x, y) at the centre of view pixel (u, v)."""
        return self.left + (u + 0.5) / self.sx - 0.5, self.top + (v + 0.5) / self.sy - 0.5

    def to_view(self, x: float, y: float) -> tuple[float, float]:
        return (x - self.left + 0.5) * self.sx - 0.5, (y - self.top + 0.5) * self.sy - 0.5


@dataclass(frozen=True)
class Marker:
    x: float  # original pixels
    y: float
    label: str
    kind: str  # a key of COLOURS


def window_level(image: np.ndarray, level: float = 127.5, window: float = 255.0) -> np.ndarray:
    """uint8 ``image`` with grey levels [level - window/2, level + window/2] stretched to
    [0, 255] (the CT/MR window; the defaults leave it as it is)."""
    low = level - window / 2
    table = np.clip((np.arange(256) - low) * 255.0 / max(window, 1.0), 0, 255)
    return cv2.LUT(image, np.round(table).astype(np.uint8))


def render_view(
    rgb: np.ndarray, viewport: Viewport, markers: list[Marker], contrast=(127.5, 255.0)
) -> np.ndarray:
    """(h, w, 3) uint8 view of ``rgb`` with the markers drawn on it; ``contrast``: the
    (level, window) of the display."""
    crop = rgb[
        viewport.top : viewport.top + viewport.height,
        viewport.left : viewport.left + viewport.width,
    ]
    crop = window_level(np.ascontiguousarray(crop), *contrast)
    magnify = viewport.sx >= 1
    view = cv2.resize(
        crop, viewport.display_size, interpolation=cv2.INTER_NEAREST if magnify else cv2.INTER_AREA
    )
    view = np.ascontiguousarray(view)
    for marker in markers:
        u, v = viewport.to_view(marker.x, marker.y)
        if not (-20 <= u <= view.shape[1] + 20 and -20 <= v <= view.shape[0] + 20):
            continue
        _draw(view, (round(u), round(v)), marker)
    return view


def _draw(view: np.ndarray, at: tuple[int, int], marker: Marker) -> None:
    colour = COLOURS[marker.kind]
    if marker.kind in ("pending", "prediction"):
        cv2.drawMarker(view, at, (0, 0, 0), cv2.MARKER_CROSS, 19, 4)
        cv2.drawMarker(view, at, colour, cv2.MARKER_CROSS, 17, 2)
    else:
        radius = 9 if marker.kind == "selected" else 6
        cv2.circle(view, at, radius + 2, (0, 0, 0), 2, cv2.LINE_AA)
        cv2.circle(view, at, radius, colour, 2, cv2.LINE_AA)
        cv2.circle(view, at, 1, colour, -1)
    if marker.label:
        origin = (at[0] + 9, at[1] - 8)
        cv2.putText(
            view, marker.label, origin, cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA
        )
        cv2.putText(
            view, marker.label, origin, cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA
        )


def nearest_marker(viewport: Viewport, u: float, v: float, points: np.ndarray) -> int | None:
    """Index of the point whose marker is within PICK_RADIUS of view pixel (u, v)."""
    if not len(points):
        return None
    shown = np.array([viewport.to_view(x, y) for x, y in points])
    distances = np.hypot(shown[:, 0] - u, shown[:, 1] - v)
    best = int(np.argmin(distances))
    return best if distances[best] <= PICK_RADIUS else None


def fit_overlay(rgb0: np.ndarray, rgb1: np.ndarray, H_0to1: np.ndarray) -> np.ndarray:
    """Image 0 warped by ``H_0to1`` (original pixels) and blended half over image 1, at
    view size: warped straight onto the small grid, so a large image stays quick."""
    height, width = rgb1.shape[:2]
    scale = VIEW_SIZE / max(width, height)
    size = (max(1, round(width * scale)), max(1, round(height * scale)))
    shift = 0.5 * scale - 0.5  # pixel centres: x' = (x + 0.5) * scale - 0.5
    to_view = np.array([[scale, 0, shift], [0, scale, shift], [0, 0, 1]])
    warped = warp_image(as_rgb(rgb0), to_view @ H_0to1, size)
    fixed = cv2.resize(as_rgb(rgb1), size, interpolation=cv2.INTER_AREA)
    return blend(warped, fixed, 0.5)
