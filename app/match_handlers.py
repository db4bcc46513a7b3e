"""What the Match tab's buttons and controls do, callable and testable without the page.

Each handler returns its outputs with the status line first (after the outcome for those
that make one; '' leaves the status box as it is). A failure in a request from the page
becomes the status line and clears the outputs (``reports_errors``); API and Python
callers get an exception.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path

import gradio as gr

from matchers import hub, views
from matchers.base import Cancelled
from matchers.export import export_zip, transform_json
from matchers.geometry import PLANAR_MODELS, SUPPORTED_METHODS, EstimatorOptions
from matchers.imageio import LoadedImage, load_image
from matchers.pipeline import PairOutcome, match_pair, reestimate
from matchers.prealign import HYPOTHESES
from matchers.reconstruction import intrinsics_for, two_view_scene
from matchers.registry import DEFAULT_MATCHER, REGISTRY, MatcherCache
from matchers.settings import DEFAULT_PREALIGN, MatchSettings
from matchers.weights import WeightsError

from .runs import SessionRuns, stoppable
from .ui_common import (
    close_resource,
    from_page,
    matcher_choices,
    reports_errors,
    session_key,
    viewer_link,
)
from .viewers import SceneViewer

APP_MAX_MATCHES = 2000  # the app's cap on matches (fitted and exported); 0 in the box = all
ESTIMATOR = EstimatorOptions()  # the defaults the geometry widgets start at
RESULTS = 8  # outputs of a match or re-fit after the outcome: status, summary, 5 views, export
STALE = (
    "⚠ **Settings changed — press Match.** The results below are for the previous settings "
    "or images; the model, method and inlier threshold re-fit them at once."
)


def ui_settings(
    matcher: str,
    resize_max: float | None,
    match_threshold: float | None,
    max_matches: float | None,
    model: str = ESTIMATOR.model,
    method: str = ESTIMATOR.method,
    threshold: float = ESTIMATOR.threshold,
    nonrigid: bool = False,
    prealign: str = DEFAULT_PREALIGN,
) -> MatchSettings:
    """The settings the Match tab's widgets describe (None: the matcher's default)."""
    if not isinstance(nonrigid, bool):  # an API caller's "false" would read as True
        raise ValueError(f"nonrigid must be true or false, not {nonrigid!r}")
    options = {"max_matches": int(max_matches or 0) or None}  # 0 or None: all
    if resize_max is not None:
        options["resize_max"] = int(resize_max)
    if match_threshold is not None:
        options["match_threshold"] = float(match_threshold)
    return MatchSettings(
        matcher,
        options,
        EstimatorOptions(model, method, float(threshold)),
        prealign,
        nonrigid,
    )


def matching_key(settings: MatchSettings) -> tuple:
    """What decides the matches (not the fit): a change needs a new match."""
    return settings.matcher, dict(settings.matcher_options), settings.prealign


def stale(outcome, matcher, resize_max, match_threshold, max_matches, prealign, path0, path1):
    """Whether the page's matching settings or image files differ from ``outcome``'s."""
    now = ui_settings(matcher, resize_max, match_threshold, max_matches, prealign=prealign)
    names = tuple(Path(path).name if path else None for path in (path0, path1))
    shown = (outcome.image0.name, outcome.image1.name)
    return matching_key(now) != matching_key(outcome.settings) or names != shown


def matchings(prealign: str) -> int:
    """The most times a pre-alignment matches the pair."""
    return HYPOTHESES + 1 if prealign == "global" else 1


def remove_folder(folder: str | None) -> None:
    if folder:
        shutil.rmtree(folder, ignore_errors=True)


def no_result(message: str) -> tuple:
    """A failed match or re-fit: no outcome, the message, every view empty."""
    return (None, message, "", None, None, None, None, None, None)


@dataclass
class MatchHandlers:
    """What the tab's buttons and controls do; the widgets' values come in by name."""

    cache: MatcherCache
    max_pixels: int
    scratch: str
    host: str
    runs: SessionRuns = field(default_factory=SessionRuns)

    def load(self, path: str | None, which: str) -> LoadedImage:
        if not path:
            raise gr.Error(f"Upload image {which} first (or pick an example).")
        return load_image(path, name=Path(path).name, max_pixels=self.max_pixels)

    @reports_errors(lambda message: (message, None))
    def preview(self, path, which, outcome, request: gr.Request | None = None):
        """The status (stale when ``outcome`` is of another image, else what was loaded)
        and the preview, labelled with the image's size (its file box names it)."""
        label = f"Image {which}"
        if not path:
            return "", gr.Image(None, label=label)
        loaded = self.load(path, which)
        size = f"{loaded.width}×{loaded.height}"
        shown = getattr(outcome, f"image{which}", None)
        if shown is not None and shown.name != loaded.name:
            status = STALE
        else:
            status = f"Image {which}: {loaded.name} ({size}, {loaded.original.dtype})."
        return status, gr.Image(views.for_display(loaded.rgb), label=f"{label} · {size}")

    def rendered(
        self,
        outcome: PairOutcome,
        inliers_only,
        fusion_mode,
        alpha,
        tile,
        same_matches=False,
        page=True,
    ):
        """The outputs of a result; ``same_matches``: the page's matches and certainty views
        still show these matches (a re-fit of all of them), so they are not sent again.
        The page gets the panels retitled for the model; an API caller (``page`` False)
        gets the images themselves."""
        same = same_matches and not inliers_only
        fusion_label, warp_label = views.result_labels(outcome)
        warped = views.warped_view(outcome)
        fused = views.fusion_view(outcome, fusion_mode, alpha, tile)
        return (
            outcome,
            views.status_text(outcome),
            views.info_markdown(outcome),
            gr.skip() if same else views.matches_view(outcome, inliers_only),
            gr.Image(warped, label=warp_label) if page else warped,
            gr.Image(fused, label=fusion_label) if page else fused,
            gr.skip() if same_matches else views.certainty_view(outcome),
            transform_json(outcome),
            None,  # a previous export no longer matches: clear it
        )

    def cancel(self, request: gr.Request | None = None) -> str:
        """The Cancel button: the session's running match stops at its next step."""
        if self.runs.cancel(session_key(request)):
            return "⏹ Cancelling: the match stops at its next step…"
        return "Nothing is running."

    def session_ended(self, request: gr.Request) -> None:
        """A closed page: its running match stops."""
        self.runs.cancel(session_key(request))

    def starting(self, matcher: str, prealign: str) -> str:
        """The status while a match runs (with the CPU cost of slow matchers)."""
        info = REGISTRY[matcher]
        slow = views.slow_warning(info, matchings(prealign))
        return f"⏳ Matching with {info.display_name}…" + (f" {slow}" if slow else "")

    @reports_errors(no_result)
    def match(
        self,
        image0: str,
        image1: str,
        matcher: str = DEFAULT_MATCHER,
        resize_max: float | None = None,
        match_threshold: float | None = None,
        max_matches: float = APP_MAX_MATCHES,
        model: str = ESTIMATOR.model,
        method: str = ESTIMATOR.method,
        threshold: float = ESTIMATOR.threshold,
        nonrigid: bool = False,
        prealign: str = DEFAULT_PREALIGN,
        inliers_only: bool = False,
        fusion_mode: str = "blend",
        alpha: float = 0.5,
        tile: float = 64,
        progress=gr.Progress(),
        request: gr.Request | None = None,
    ):
        progress(0.05, desc="Loading images")
        loaded0, loaded1 = self.load(image0, "0"), self.load(image1, "1")
        settings = ui_settings(
            matcher,
            resize_max,
            match_threshold,
            max_matches,
            model,
            method,
            threshold,
            nonrigid,
            prealign,
        )
        progress(0.15, desc=f"Matching with {REGISTRY[matcher].display_name}")
        session = session_key(request)
        flag = self.runs.start(session)
        try:
            outcome = match_pair(
                loaded0,
                loaded1,
                self.cache.get(matcher, **settings.matcher_options),
                settings,
                progress=stoppable(
                    lambda fraction, stage: progress(0.15 + 0.7 * fraction, desc=stage), flag
                ),
            )
            if flag.is_set():
                raise Cancelled("the match was cancelled")
        except Cancelled:
            if not from_page(request):
                raise gr.Error("The match was cancelled.") from None
            kept = "⏹ **Cancelled.** The results below are still those of the previous match."
            return (gr.skip(), kept) + (gr.skip(),) * (RESULTS - 1)
        finally:
            self.runs.finish(session, flag)
        progress(0.85, desc="Rendering")
        return self.rendered(
            outcome, inliers_only, fusion_mode, alpha, tile, page=from_page(request)
        )

    @reports_errors(no_result)
    def reestimate(
        self,
        outcome: PairOutcome | None,
        model: str = ESTIMATOR.model,
        method: str = ESTIMATOR.method,
        threshold: float = ESTIMATOR.threshold,
        nonrigid: bool = False,
        inliers_only: bool = False,
        fusion_mode: str = "blend",
        alpha: float = 0.5,
        tile: float = 64,
        request: gr.Request | None = None,
    ):
        """The outcome's matches re-fitted with the page's model, method and threshold
        (nothing happens in the page before a match)."""
        if outcome is None:
            if from_page(request):
                return (gr.skip(), "") + (gr.skip(),) * (RESULTS - 1)
            raise gr.Error("Match a pair first; re-estimating reuses its matches.")
        settings = outcome.settings.with_estimator(
            model=model, method=method, threshold=float(threshold)
        )
        settings = replace(settings, nonrigid=bool(nonrigid))
        refitted = reestimate(outcome, settings)
        page = from_page(request)
        return self.rendered(refitted, inliers_only, fusion_mode, alpha, tile, page, page)

    def reestimate_model(
        self,
        outcome,
        model,
        method,
        threshold,
        nonrigid,
        inliers_only,
        fusion_mode,
        alpha,
        tile,
        request: gr.Request | None = None,
    ):
        """A new model from the page: the methods it supports and the re-fit, in one step."""
        method = method_for(model, method)
        refit = self.reestimate(
            outcome,
            model,
            method,
            threshold,
            nonrigid,
            inliers_only,
            fusion_mode,
            alpha,
            tile,
            request=request,
        )
        return (gr.Dropdown(choices=list(SUPPORTED_METHODS[model]), value=method), *refit)

    def refit_status(self, text, outcome, *matching):
        """The status box after a re-fit: stale when the result is, else the re-fit's own
        (or its error's)."""
        if outcome is not None and stale(outcome, *matching):
            return STALE
        return text or gr.skip()

    def flag_stale(self, outcome, *matching):
        """The status after a matching setting changed: stale when the shown result was
        matched otherwise, else the result's own status (no result: unchanged)."""
        if outcome is None:
            return gr.skip()
        if stale(outcome, *matching):
            return STALE
        return views.status_text(outcome)

    @reports_errors(lambda message: (message, None))
    def inliers_only(self, outcome, inliers_only, request: gr.Request | None = None):
        view = None if outcome is None else views.matches_view(outcome, inliers_only)
        return "", view

    @reports_errors(lambda message: (message, None))
    def fusion(self, outcome, fusion_mode, alpha, tile, request: gr.Request | None = None):
        view = None if outcome is None else views.fusion_view(outcome, fusion_mode, alpha, tile)
        return "", view

    @reports_errors(lambda message: (message, None, None))
    def export(self, outcome, previous_folder, request: gr.Request | None = None):
        if outcome is None:
            raise gr.Error("Match a pair first; there is nothing to export yet.")
        remove_folder(previous_folder)
        folder = tempfile.mkdtemp(dir=self.scratch)
        stem = f"{Path(outcome.image0.name).stem}__{Path(outcome.image1.name).stem}"
        path = Path(folder) / f"matchanything_{stem}.zip"
        path.write_bytes(export_zip(outcome))
        return "", str(path), folder

    @reports_errors(lambda message: (message, "", None))
    def view3d(
        self, outcome, fov_deg, previous, progress=gr.Progress(), request: gr.Request | None = None
    ):
        if outcome is None:
            raise gr.Error("Match a pair first; the 3D view is built from its matches.")
        progress(0.2, desc="Relative pose and triangulation")
        K0 = intrinsics_for(outcome.image0, None if outcome.image0.focal_35mm else fov_deg)
        K1 = intrinsics_for(outcome.image1, None if outcome.image1.focal_35mm else fov_deg)
        result = two_view_scene(outcome.image0.rgb, outcome.image1.rgb, outcome.matches, K0, K1)
        if not result.success:
            raise gr.Error(
                f"No 3D interpretation: {result.reason}. Try the fundamental model or more "
                "matches (a higher resolution or a lower match threshold)."
            )
        problem = views.baseline_problem(outcome, len(result.scene.points), result.num_inliers)
        if problem:
            raise gr.Error(f"{problem}.")
        close_resource(previous)
        viewer = SceneViewer(result.scene, host=self.host)
        detail = f"{len(result.scene.points)} points, {result.num_inliers} pose inliers"
        return "", viewer_link(self.host, viewer.port, detail), viewer


def lacks_weights(name: str) -> bool:
    info = REGISTRY[name]
    return info.needs_weights and info.missing_weights() is not None


def matcher_changed(name):
    """The note, resolution and threshold that go with a newly chosen matcher, and the
    Download button when its weights are missing."""
    info = REGISTRY[name]
    conf = info.default_conf()
    download = gr.Button(visible=lacks_weights(name))
    return views.matcher_note(info), conf["resize_max"], conf["match_threshold"], download


def download_weights(name, progress=gr.Progress()):
    """Fetch the files ``name`` lacks, with progress in the page: the status line says what
    arrived, or why not and the manual route; the choices and the note show the new state."""
    try:
        paths = hub.download_matcher(name, lambda fraction, text: progress(fraction, desc=text))
        text = f"Downloaded {', '.join(path.name for path in paths)}: {name} is ready."
    except WeightsError as error:
        text = f"**Error:** {error}"
    return (
        text,
        gr.Dropdown(choices=matcher_choices(), value=name),
        views.matcher_note(REGISTRY[name]),
        gr.Button(visible=lacks_weights(name)),
    )


def method_for(model: str, method: str) -> str:
    """``method`` when ``model`` supports it, else the default."""
    return method if method in SUPPORTED_METHODS[model] else ESTIMATOR.method


def show_certainty(outcome):
    return gr.Image(visible=outcome is not None and outcome.matches.is_dense)


def show_fusion_controls(outcome):
    """The fusion's mode and sliders, for planar fits (F and E show epipolar lines there)."""
    return gr.Column(visible=outcome is None or outcome.geometry.model in PLANAR_MODELS)


def show_status(text: str):
    """The status box from a handler's status state ('' leaves it as it is)."""
    return text or gr.skip()
