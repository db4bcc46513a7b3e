"""Pure rendering for the Annotate tab: a zoomable view of one image with numbered
landmark markers, the mapping of a click in that view back to image pixels, and the
live overlay of the landmarks' fit.

A view shows the crop ``[left, left + width) x [top, top + height)`` of the original image
resized by (sx, sy); a view pixel u has its centre at original x = left + (u + 0.5) / sx
- 0.5 (OpenCV's resize convention), so markers and clicks use the same two formulas. A
magnified view's crop may start between pixels, so zooming about a point keeps it
exactly in place; a shrunk view's crop is integer-aligned.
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


def view_size(image_size: tuple[int, int]) -> tuple[int, int]:
    """(width, height) in display pixels of a view of an image of ``image_size`` (W, H)."""
    scale = VIEW_SIZE / max(image_size)
    return tuple(max(1, round(side * scale)) for side in image_size)


@dataclass(frozen=True)
class Viewport:
    left: float  # original pixels; whole when the view is shrunk
    top: float
    width: int  # crop size in original pixels
    height: int
    sx: float  # display pixels per original pixel
    sy: float

    @staticmethod
    def crop_size(image_size: tuple[int, int], zoom: float) -> tuple[int, int]:
        """(width, height) in original pixels of the crop of ``image_size`` at ``zoom``."""
        return tuple(max(1, min(side, round(side / zoom))) for side in image_size)

    @classmethod
    def around(cls, image_size: tuple[int, int], zoom: float, centre) -> Viewport:
        """The crop of ``image_size`` (W, H) magnified ``zoom`` times around ``centre``
        (x, y), kept inside the image, scaled to fit VIEW_SIZE."""
        width, height = image_size
        crop_w, crop_h = cls.crop_size(image_size, zoom)
        cx, cy = centre if centre is not None else (width / 2, height / 2)
        left = float(np.clip(cx - crop_w / 2, 0, width - crop_w))
        top = float(np.clip(cy - crop_h / 2, 0, height - crop_h))
        display_w, display_h = view_size(image_size)  # at every zoom: the page does not move
        sx, sy = display_w / crop_w, display_h / crop_h
        if min(sx, sy) < 1:  # shrunk: an integer-aligned crop, resized by area
            left, top = round(left), round(top)
        return cls(left, top, crop_w, crop_h, sx, sy)

    @classmethod
    def keeping(cls, image_size: tuple[int, int], zoom: float, point, fraction) -> Viewport:
        """The view at ``zoom`` that shows original ``point`` (x, y) at ``fraction`` (fx, fy)
        of its width and height, unless the image's edge is in the way: exactly when
        magnified, else to within half an original pixel (under half a display pixel)."""
        crop = cls.crop_size(image_size, zoom)
        centre = [p + 0.5 + (0.5 - f) * c for p, f, c in zip(point, fraction, crop, strict=True)]
        return cls.around(image_size, zoom, centre)

    @property
    def centre(self) -> tuple[float, float]:
        """The centre that ``around`` turns back into this crop."""
        return self.left + self.width / 2, self.top + self.height / 2

    def at_fraction(self, fx: float, fy: float) -> tuple[float, float]:
        """Original (x, y) shown at fraction (fx, fy) of the view's width and height."""
        return self.left + fx * self.width - 0.5, self.top + fy * self.height - 0.5

    @property
    def magnified(self) -> bool:
        return min(self.sx, self.sy) >= 1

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
    x0, y0 = int(viewport.left), int(viewport.top)
    if viewport.magnified:  # nearest pixels, from a crop that may start between pixels
        region = rgb[y0 : y0 + viewport.height + 2, x0 : x0 + viewport.width + 2]
        region = window_level(np.ascontiguousarray(region), *contrast)
        (u0, v0), sx, sy = viewport.to_view(x0, y0), viewport.sx, viewport.sy
        to_view = np.array([[sx, 0, u0], [0, sy, v0]])
        view = cv2.warpAffine(
            region,
            to_view,
            viewport.display_size,
            flags=cv2.INTER_NEAREST,
            borderMode=cv2.BORDER_REPLICATE,
        )
    else:
        crop = rgb[y0 : y0 + viewport.height, x0 : x0 + viewport.width]
        crop = window_level(np.ascontiguousarray(crop), *contrast)
        view = cv2.resize(crop, viewport.display_size, interpolation=cv2.INTER_AREA)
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
    size = view_size((width, height))
    shift = 0.5 * scale - 0.5  # pixel centres: x' = (x + 0.5) * scale - 0.5
    to_view = np.array([[scale, 0, shift], [0, scale, shift], [0, 0, 1]])
    warped = warp_image(as_rgb(rgb0), to_view @ H_0to1, size)
    fixed = cv2.resize(as_rgb(rgb1), size, interpolation=cv2.INTER_AREA)
    return blend(warped, fixed, 0.5)
