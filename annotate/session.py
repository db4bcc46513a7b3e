"""One annotator's state in the Annotate tab, and the edits a click or button makes.

No gradio here: the tab turns events into these calls and shows ``render()``. Every
edit goes straight to the store (one transaction each); the session only remembers
what is on screen: the pair, a point waiting for its partner, the selected landmark,
the matcher's suggestions and the zoom of each view.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from matchers.base import Matcher
from matchers.imageio import load_image
from matchers.pipeline import chance_warning, match_pair
from matchers.prepare import to_grey
from matchers.settings import MatchSettings

from . import project
from .assist import (
    Prediction,
    compare_annotators,
    fit_transform,
    leave_one_out,
    outlier_flags,
    predict_partner,
    spread_suggestions,
)
from .store import LandmarkStore, StoreError
from .viewport import Marker, Viewport, fit_overlay, nearest_marker, render_view

QA_COLUMNS = ["#", "x0", "y0", "x1", "y1", "LOO residual (px)", "outlier", "annotator"]
SUGGESTIONS = 10  # how many matches "suggest from matcher" proposes
ZOOM_RANGE = (1.0, 16.0)  # a view's magnification, as its slider offers it
ZOOM_DECIMALS = 2  # a zoom made by a factor is rounded to this (the slider's step)


@dataclass
class Pending:
    which: int  # the image the lone point is in
    x: float
    y: float


@dataclass
class AnnotateSession:
    project: str | None = None
    pair_id: int | None = None
    rgb: tuple = (None, None)  # (image 0, image 1) as RGB uint8
    grey: tuple = (None, None)  # float32, for the correlation refinement
    zoom: list = field(default_factory=lambda: [1.0, 1.0])
    centre: list = field(default_factory=lambda: [None, None])
    pending: Pending | None = None
    prediction: Prediction | None = None
    selected: int | None = None  # landmark id
    suggestions: list = field(default_factory=list)  # rows x0, y0, x1, y1, confidence
    qa_model: str = "affine"
    contrast: list = field(default_factory=lambda: [(127.5, 255.0), (127.5, 255.0)])  # display

    # Pair ---------------------------------------------------------------------

    def open_pair(self, store: LandmarkStore, pair_id: int) -> str:
        pair = store.pair(pair_id)
        self.images = tuple(
            load_image(project.image_path(store, i), max_pixels=400_000_000)
            for i in (pair.image0, pair.image1)
        )
        images = [image.rgb for image in self.images]
        self.pair_id, self.rgb = pair_id, tuple(images)
        self.grey = tuple(to_grey(image).astype(np.float32) for image in images)
        self.zoom, self.centre = [1.0, 1.0], [None, None]
        self.pending = self.prediction = self.selected = None
        self.suggestions = []
        return f"Opened {pair.name}."

    def open_next_pair(self, store: LandmarkStore) -> str:
        """Open the project's pair after the open one (the first after the last)."""
        ids = [pair.id for pair in store.pairs(self.project)] if self.project else []
        if not ids:
            raise StoreError("Open a project with pairs first.")
        after = ids.index(self.pair_id) + 1 if self.pair_id in ids else 0
        return self.open_pair(store, ids[after % len(ids)])

    def _require_pair(self) -> int:
        if self.pair_id is None:
            raise StoreError("Open or add an image pair first.")
        return self.pair_id

    def _size(self, which: int) -> tuple[int, int]:
        height, width = self.rgb[which].shape[:2]
        return width, height

    def viewport(self, which: int) -> Viewport:
        return Viewport.around(self._size(which), self.zoom[which], self.centre[which])

    def points(self, store: LandmarkStore) -> tuple[list, np.ndarray, np.ndarray]:
        marks = store.landmarks(self._require_pair())
        points = np.array([[m.x0, m.y0, m.x1, m.y1] for m in marks], np.float64).reshape(-1, 4)
        return marks, points[:, :2], points[:, 2:]

    # Clicks and buttons ----------------------------------------------------------

    def click(self, store: LandmarkStore, which: int, u: float, v: float, annotator: str) -> str:
        """A click at view pixel (u, v) of image ``which``: moves the selected landmark,
        selects the marker under it, completes a pending pair, or starts one. The view
        clicked never moves; selecting brings the partner into the other view if needed."""
        self._require_pair()
        x, y = self.viewport(which).to_image(u, v)
        marks, *points = self.points(store)
        if self.selected is not None:
            mark = next(m for m in marks if m.id == self.selected)
            moved = [mark.x0, mark.y0, mark.x1, mark.y1]
            moved[2 * which : 2 * which + 2] = [x, y]
            store.move(mark.id, *moved, annotator)
            self.selected = None
            return f"Moved landmark {self._number(marks, mark.id)} in image {which}."
        hit = None if self.pending else nearest_marker(self.viewport(which), u, v, points[which])
        if hit is not None:
            self.selected = marks[hit].id
            self._bring_into_view(1 - which, points[1 - which][hit])
            return (
                f"Selected landmark {hit + 1}: click in either image to move its point there, "
                "or press Delete."
            )
        if self.pending is not None and self.pending.which != which:
            ends = {self.pending.which: (self.pending.x, self.pending.y), which: (x, y)}
            return self._add(store, *ends[0], *ends[1], annotator, marks)
        self.pending = Pending(which, x, y)
        self.prediction = self._predict(points)
        hint = "; or Accept prediction" if self.prediction else ""
        return (
            f"Point in image {which} at ({x:.1f}, {y:.1f}): click its partner in "
            f"image {1 - which}{hint}."
        )

    def _predict(self, points) -> Prediction | None:
        pending = self.pending
        source, target = (0, 1) if pending.which == 0 else (1, 0)
        return predict_partner(
            (pending.x, pending.y),
            points[source],
            points[target],
            self.grey[source],
            self.grey[target],
            self.qa_model,
        )

    def _add(self, store, x0, y0, x1, y1, annotator, marks) -> str:
        store.add(self.pair_id, x0, y0, x1, y1, annotator)
        self.pending = self.prediction = None
        return f"Added landmark {len(marks) + 1}."

    def accept_prediction(self, store: LandmarkStore, annotator: str) -> str:
        if self.pending is None or self.prediction is None:
            raise StoreError("Click a point first; its predicted partner can then be accepted.")
        marks, *_ = self.points(store)
        ends = {self.pending.which: (self.pending.x, self.pending.y)}
        ends[1 - self.pending.which] = self.prediction.point
        return self._add(store, *ends[0], *ends[1], annotator, marks)

    def delete_selected(self, store: LandmarkStore, annotator: str) -> str:
        if self.selected is None:
            raise StoreError("Select a landmark first (click its marker or its table row).")
        marks, *_ = self.points(store)
        number = self._number(marks, self.selected)
        store.delete(self.selected, annotator)
        self.selected = None
        return f"Deleted landmark {number}."

    def select_row(self, store: LandmarkStore, row: int) -> str:
        marks, points0, points1 = self.points(store)
        if not 0 <= row < len(marks):
            raise StoreError(f"There is no landmark in row {row + 1}.")
        self.selected, self.pending, self.prediction = marks[row].id, None, None
        self.centre = [tuple(points0[row]), tuple(points1[row])]
        return f"Selected landmark {row + 1}."

    def cancel(self) -> str:
        self.pending = self.prediction = self.selected = None
        return "Nothing selected."

    def undo(self, store: LandmarkStore) -> str:
        self.selected = None
        return "Undid the last edit." if store.undo(self._require_pair()) else "Nothing to undo."

    def redo(self, store: LandmarkStore) -> str:
        self.selected = None
        return "Redid an edit." if store.redo(self._require_pair()) else "Nothing to redo."

    def _bring_into_view(self, which: int, point) -> None:
        """Centre view ``which`` on ``point`` (x, y) unless it already shows it."""
        view = self.viewport(which)
        u, v = view.to_view(*point)
        width, height = view.display_size
        if not (0 <= u < width and 0 <= v < height):
            self.centre[which] = tuple(point)

    def zoom_to(self, which: int, zoom: float) -> str:
        """The zoom slider: view ``which`` at ``zoom`` about its centre, where a pan or the
        wheel left it or on the landmark picked in the table."""
        self._require_pair()
        self.zoom[which] = float(zoom)
        return f"Image {which} zoomed {zoom:g}x about the view's centre; {self._extent(which)}."

    def zoom_at(self, which: int, factor: float, fx: float, fy: float) -> str:
        """Zoom view ``which`` by ``factor`` (kept in ZOOM_RANGE) about the image point at
        fraction (fx, fy) of the view's width and height, which stays where it is on screen
        (as the edges of the image allow)."""
        self._require_pair()
        fraction = float(np.clip(fx, 0, 1)), float(np.clip(fy, 0, 1))
        point = self.viewport(which).at_fraction(*fraction)
        zoom = float(np.clip(round(self.zoom[which] * factor, ZOOM_DECIMALS), *ZOOM_RANGE))
        self.zoom[which] = zoom
        self.centre[which] = Viewport.keeping(self._size(which), zoom, point, fraction).centre
        return f"Image {which} zoomed {zoom:g}x at the pointer; {self._extent(which)}."

    def pan(self, which: int, dfx: float, dfy: float) -> str:
        """Move the image in view ``which`` by (dfx, dfy) fractions of the view's width and
        height (the image follows a drag), keeping the view inside the image."""
        self._require_pair()
        viewport = self.viewport(which)
        x, y = viewport.centre
        centre = x - dfx * viewport.width, y - dfy * viewport.height
        self.centre[which] = Viewport.around(self._size(which), self.zoom[which], centre).centre
        return f"Image {which} panned; {self._extent(which)}."

    def _extent(self, which: int) -> str:
        view = self.viewport(which)
        x, y = (view.left, view.left + view.width), (view.top, view.top + view.height)
        return f"showing x {x[0]:.1f}-{x[1]:.1f}, y {y[0]:.1f}-{y[1]:.1f}"

    def set_contrast(self, which: int, level: float, window: float) -> None:
        """The display window of image ``which`` (grey levels 0-255; landmarks unchanged)."""
        self.contrast[which] = (float(level), float(window))

    @staticmethod
    def _number(marks, landmark_id: int) -> int:
        return next(i for i, m in enumerate(marks) if m.id == landmark_id) + 1

    # Suggestions -------------------------------------------------------------------

    def suggest(self, store: LandmarkStore, matcher: Matcher, settings: MatchSettings) -> str:
        """Well-spread inlier matches to accept or reject: the pair registered through the
        pair pipeline with ``matcher`` as ``settings`` say, fitting a homography when the
        QA model is one, else an affine."""
        _, points0, _ = self.points(store)
        model = "homography" if self.qa_model == "homography" else "affine"
        outcome = match_pair(*self.images, matcher, settings.with_estimator(model=model))
        matches, geometry = outcome.matches, outcome.geometry
        if outcome.global_only:
            self.suggestions = []
            return (
                "No suggestions: no matching was kept; the global alignment alone has no "
                "local matches to offer. Try another matcher or place a few landmarks."
            )
        if not geometry.success:
            self.suggestions = []
            return f"No suggestions: {geometry.reason}."
        rows = spread_suggestions(matches, geometry.inliers, SUGGESTIONS, points0)
        self.suggestions = [tuple(row) for row in rows]
        message = (
            f"{len(rows)} suggestions from {len(matches)} matches "
            f"({geometry.num_inliers} {model} inliers): accept or reject S1."
        )
        warning = chance_warning(geometry, outcome.chance_inliers)
        return f"{message} ⚠ {warning}" if warning else message

    def accept_suggestion(self, store: LandmarkStore, annotator: str) -> str:
        if not self.suggestions:
            raise StoreError("No suggestion is waiting; press Suggest from matcher first.")
        marks, *_ = self.points(store)
        x0, y0, x1, y1, _ = self.suggestions.pop(0)
        return self._add(store, x0, y0, x1, y1, annotator, marks)

    def accept_suggestions(self, store: LandmarkStore, annotator: str, picked) -> str:
        """Add the suggestions labelled in ``picked`` ("S1", "S3", ...) as landmarks and
        reject the others."""
        if not self.suggestions:
            raise StoreError("No suggestion is waiting; press Suggest from matcher first.")
        marks, *_ = self.points(store)
        picked = set(picked or ())
        kept = [row for k, row in enumerate(self.suggestions) if f"S{k + 1}" in picked]
        for x0, y0, x1, y1, _ in kept:  # one edit each: Undo takes them back one by one
            store.add(self.pair_id, x0, y0, x1, y1, annotator)
        rejected = len(self.suggestions) - len(kept)
        self.suggestions = []
        return (
            f"Added {len(kept)} suggestions as landmarks ({len(marks) + len(kept)} now); "
            f"rejected {rejected}."
        )

    def reject_suggestion(self) -> str:
        if not self.suggestions:
            raise StoreError("No suggestion is waiting.")
        self.suggestions.pop(0)
        return f"Rejected; {len(self.suggestions)} suggestions left."

    # What is shown -------------------------------------------------------------------

    def display(self, store: LandmarkStore) -> tuple:
        """(view of image 0, view of image 1, QA table, fit overlay or None): the landmarks
        read once; the overlay is image 0 warped by their QA-model fit over image 1."""
        marks, points0, points1 = self.points(store)
        H = fit_transform(points0, points1, self.qa_model)
        overlay = None if H is None else fit_overlay(*self.rgb, H)
        residuals = leave_one_out(points0, points1, self.qa_model)
        flags = outlier_flags(residuals)
        table = [
            [
                i + 1,
                round(m.x0, 2),
                round(m.y0, 2),
                round(m.x1, 2),
                round(m.y1, 2),
                None if np.isnan(r) else round(float(r), 2),
                "yes" if flag else "",
                m.annotator,
            ]
            for i, (m, r, flag) in enumerate(zip(marks, residuals, flags, strict=True))
        ]
        views = []
        for which, points in ((0, points0), (1, points1)):
            markers = [
                Marker(
                    *points[i],
                    str(i + 1),
                    "selected" if m.id == self.selected else "outlier" if flags[i] else "landmark",
                )
                for i, m in enumerate(marks)
            ]
            markers += [
                Marker(row[2 * which], row[2 * which + 1], f"S{k + 1}", "suggestion")
                for k, row in enumerate(self.suggestions)
            ]
            if self.pending is not None and self.pending.which == which:
                markers.append(Marker(self.pending.x, self.pending.y, "", "pending"))
            if self.prediction is not None and self.pending.which != which:
                markers.append(Marker(*self.prediction.point, "?", "prediction"))
            views.append(
                render_view(self.rgb[which], self.viewport(which), markers, self.contrast[which])
            )
        return views[0], views[1], table, overlay

    def compare(self, store: LandmarkStore, first: str, second: str) -> str:
        marks, points0, points1 = self.points(store)
        by = {
            name: [i for i, m in enumerate(marks) if m.annotator == name]
            for name in (first, second)
        }
        if not by[first] or not by[second]:
            return f"Both {first!r} and {second!r} need landmarks on this pair to be compared."
        a, b = by[first], by[second]
        agreement = compare_annotators(points0[a], points1[a], points0[b], points1[b])
        if not agreement.matched:
            return f"No landmark of {first} has a counterpart of {second} within 15 px."
        return (
            f"**{first} vs {second}**: {agreement.matched} landmarks in common "
            f"({agreement.only_first} only {first}, {agreement.only_second} only {second}). "
            f"Image 0: mean {agreement.distance0.mean():.2f} px apart; image 1: mean "
            f"{agreement.distance1.mean():.2f} px, median {np.median(agreement.distance1):.2f} px, "
            f"max {agreement.distance1.max():.2f} px."
        )
