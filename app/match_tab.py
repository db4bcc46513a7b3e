"""The Match tab: upload or pick a pair, match, inspect, warp, fuse, export.

``MatchHandlers`` holds the tab's handlers, each a method that can be called and tested
without the page; ``add_match_tab`` lays the widgets out and wires them. The public
``/match`` and ``/reestimate`` endpoints take named parameters (their names below).
"""

from __future__ import annotations

import json
import shutil
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import gradio as gr

from matchers import views
from matchers.export import export_zip, transform_json
from matchers.geometry import SUPPORTED_METHODS, EstimatorOptions
from matchers.imageio import LoadedImage, load_image
from matchers.pipeline import PairOutcome, match_pair, reestimate
from matchers.prealign import HYPOTHESES
from matchers.reconstruction import intrinsics_for, two_view_scene
from matchers.registry import DEFAULT_MATCHER, REGISTRY, MatcherCache
from matchers.rotation import TURNS
from matchers.settings import DEFAULT_PREALIGN, MatchSettings

from .ui_common import (
    close_resource,
    fov_slider,
    matcher_label,
    prealign_radio,
    user_errors,
    viewer_link,
)
from .viewers import SceneViewer

EXAMPLES_DIR = Path(__file__).resolve().parents[1] / "assets" / "examples"
APP_MODELS = ("affine", "similarity", "homography", "fundamental")
APP_MAX_MATCHES = 2000  # the app's cap on matches (drawn and fitted); 0 in the box = all
FUSION_MODES = [
    ("Blend", "blend"),
    ("Checkerboard", "checkerboard"),
    ("Difference", "difference"),
    ("False colour", "false_colour"),
    ("Edges", "edges"),
]
ESTIMATOR = EstimatorOptions()  # the defaults the geometry widgets start at


def example_pairs(folder: Path = EXAMPLES_DIR) -> list[tuple[str, str, str]]:
    """(label, image0 path, image1 path) of the bundled gallery."""
    manifest = folder / "pairs.json"
    if not manifest.exists():
        return []
    return [
        (p["label"], str(folder / p["image0"]), str(folder / p["image1"]))
        for p in json.loads(manifest.read_text())
    ]


def ui_settings(
    matcher: str,
    resize_max: float | None,
    match_threshold: float | None,
    max_matches: float | None,
    model: str,
    method: str,
    threshold: float,
    nonrigid: bool,
    prealign: str,
) -> MatchSettings:
    """The settings the Match tab's widgets describe (None: the matcher's default)."""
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
        bool(nonrigid),
    )


def matchings(prealign: str) -> int:
    """The most times a pre-alignment matches the pair."""
    return {"global": HYPOTHESES + 1, "quarter-turns": len(TURNS)}.get(prealign, 1)


def remove_folder(folder: str | None) -> None:
    if folder:
        shutil.rmtree(folder, ignore_errors=True)


@dataclass
class MatchHandlers:
    """What the tab's buttons and controls do; the widgets' values come in by name."""

    cache: MatcherCache
    max_pixels: int
    scratch: str
    host: str

    def load(self, path: str | None, which: str) -> LoadedImage:
        if not path:
            raise gr.Error(f"Upload image {which} first (or pick an example).")
        return load_image(path, name=Path(path).name, max_pixels=self.max_pixels)

    @user_errors
    def preview(self, path):
        return None if not path else views.for_display(self.load(path, "").rgb)

    def rendered(self, outcome: PairOutcome, inliers_only, fusion_mode, alpha, tile):
        return (
            outcome,
            views.info_markdown(outcome),
            views.matches_view(outcome, inliers_only),
            views.warped_view(outcome),
            views.fusion_view(outcome, fusion_mode, alpha, tile),
            views.certainty_view(outcome),
            transform_json(outcome),
            None,  # a previous export no longer matches: clear it
        )

    @user_errors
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
        info = REGISTRY[matcher]
        slow = views.slow_warning(info, matchings(prealign))
        if slow:
            gr.Warning(slow)
        progress(0.15, desc=f"Matching with {info.display_name}")
        outcome = match_pair(
            loaded0,
            loaded1,
            self.cache.get(matcher, **settings.matcher_options),
            settings,
            progress=lambda fraction, stage: progress(0.15 + 0.7 * fraction, desc=stage),
        )
        progress(0.85, desc="Rendering")
        return self.rendered(outcome, inliers_only, fusion_mode, alpha, tile)

    @user_errors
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
    ):
        if outcome is None:
            raise gr.Error("Match a pair first; re-estimating reuses its matches.")
        settings = outcome.settings.with_estimator(
            model=model, method=method, threshold=float(threshold)
        )
        settings = replace(settings, nonrigid=bool(nonrigid))
        return self.rendered(reestimate(outcome, settings), inliers_only, fusion_mode, alpha, tile)

    @user_errors
    def inliers_only(self, outcome, inliers_only):
        return None if outcome is None else views.matches_view(outcome, inliers_only)

    @user_errors
    def fusion(self, outcome, fusion_mode, alpha, tile):
        return None if outcome is None else views.fusion_view(outcome, fusion_mode, alpha, tile)

    @user_errors
    def export(self, outcome, previous_folder):
        if outcome is None:
            raise gr.Error("Match a pair first; there is nothing to export yet.")
        remove_folder(previous_folder)
        folder = tempfile.mkdtemp(dir=self.scratch)
        stem = f"{Path(outcome.image0.name).stem}__{Path(outcome.image1.name).stem}"
        path = Path(folder) / f"matchanything_{stem}.zip"
        path.write_bytes(export_zip(outcome))
        return str(path), folder

    @user_errors
    def view3d(self, outcome, fov_deg, previous, progress=gr.Progress()):
        if outcome is None:
            raise gr.Error("Match a pair first; the 3D view is built from its matches.")
        progress(0.2, desc="Relative pose and triangulation")
        K0 = intrinsics_for(outcome.image0, None if outcome.image0.focal_35mm else fov_deg)
        K1 = intrinsics_for(outcome.image1, None if outcome.image1.focal_35mm else fov_deg)
        result = two_view_scene(outcome.image0.rgb, outcome.image1.rgb, outcome.matches, K0, K1)
        if not result.success:
            raise gr.Error(f"No 3D interpretation: {result.reason}")
        close_resource(previous)
        viewer = SceneViewer(result.scene, host=self.host)
        detail = f"{len(result.scene.points)} points, {result.num_inliers} pose inliers"
        return viewer_link(self.host, viewer.port, detail), viewer


def matcher_changed(name):
    """The note, resolution and threshold that go with a newly chosen matcher."""
    info = REGISTRY[name]
    conf = info.default_conf()
    return views.matcher_note(info), conf["resize_max"], conf["match_threshold"]


def model_changed(model, method):
    choices = list(SUPPORTED_METHODS[model])
    return gr.Dropdown(choices=choices, value=method if method in choices else ESTIMATOR.method)


def show_certainty(outcome):
    return gr.Image(visible=outcome is not None and outcome.matches.is_dense)


def add_match_tab(
    handlers: MatchHandlers, examples_dir: Path = EXAMPLES_DIR
) -> tuple[gr.File, gr.File, gr.Markdown, gr.Button]:
    """Build the tab inside the current Blocks; returns its two file fields, its summary and
    its *Annotate this pair* button, which the app wires to the Annotate tab."""
    default_conf = REGISTRY[DEFAULT_MATCHER].default_conf()
    outcome_state = gr.State(None)
    # Each session's export lives in its own folder inside the app's scratch folder: removed
    # when the session ends or after an hour, and all of it when the app stops.
    export_folder = gr.State(None, time_to_live=3600, delete_callback=remove_folder)
    viewer_state = gr.State(None, time_to_live=3600, delete_callback=close_resource)
    with gr.Tab("Match"):
        with gr.Row():
            with gr.Column(scale=2):
                with gr.Row():
                    file0 = gr.File(label="Image 0 (source / moving)", elem_id="file0")
                    file1 = gr.File(label="Image 1 (target / fixed)", elem_id="file1")
                with gr.Row():
                    preview0 = gr.Image(
                        label="Image 0", interactive=False, height=200, elem_id="preview0"
                    )
                    preview1 = gr.Image(
                        label="Image 1", interactive=False, height=200, elem_id="preview1"
                    )
                with gr.Row():
                    match_button = gr.Button("Match", variant="primary", elem_id="match")
                    reestimate_button = gr.Button("Re-estimate", elem_id="reestimate")
                pairs = example_pairs(examples_dir)
                if pairs:
                    gr.Examples(
                        [[p0, p1] for _, p0, p1 in pairs],
                        inputs=[file0, file1],
                        example_labels=[label for label, _, _ in pairs],
                        label="Examples",
                    )
                with gr.Accordion("Matching", open=True):
                    matcher = gr.Dropdown(
                        [(matcher_label(info), name) for name, info in REGISTRY.items()],
                        value=DEFAULT_MATCHER,
                        label="Matcher",
                        elem_id="matcher",
                    )
                    matcher_note = gr.Markdown(
                        REGISTRY[DEFAULT_MATCHER].description, elem_id="matcher_note"
                    )
                    resize = gr.Slider(
                        256,
                        2560,
                        value=default_conf["resize_max"],
                        step=32,
                        label="Matching resolution (longest edge, px)",
                    )
                    match_threshold = gr.Slider(
                        0.0,
                        1.0,
                        value=default_conf["match_threshold"],
                        step=0.01,
                        label="Match threshold (minimum confidence)",
                    )
                    max_matches = gr.Number(
                        APP_MAX_MATCHES, precision=0, minimum=0, label="Maximum matches (0 = all)"
                    )
                    prealign = prealign_radio("prealign")
                with gr.Accordion("Geometry", open=True):
                    model = gr.Radio(
                        list(APP_MODELS),
                        value=ESTIMATOR.model,
                        label="Geometric model",
                        elem_id="model",
                    )
                    method = gr.Dropdown(
                        list(SUPPORTED_METHODS[ESTIMATOR.model]),
                        value=ESTIMATOR.method,
                        label="Robust method",
                        elem_id="method",
                    )
                    threshold = gr.Slider(
                        0.5,
                        20.0,
                        value=ESTIMATOR.threshold,
                        step=0.5,
                        label="Inlier threshold (px)",
                    )
                    nonrigid = gr.Checkbox(
                        False,
                        label="Non-rigid warp: B-spline deformation on top of the affine "
                        "(tissue sections)",
                        elem_id="nonrigid",
                    )
            with gr.Column(scale=3):
                info = gr.Markdown(
                    "Upload two images or pick an example, then press **Match**.",
                    label="Summary",
                    elem_id="info",
                )
                inliers_only = gr.Checkbox(False, label="Inliers only", elem_id="inliers_only")
                matches_image = gr.Image(
                    label="Matches, coloured by confidence",
                    format="png",
                    interactive=False,
                    elem_id="matches",
                )
                with gr.Row():
                    warped_image = gr.Image(
                        label="Image 0 warped onto image 1",
                        format="png",
                        interactive=False,
                        elem_id="warped",
                    )
                    fusion_image = gr.Image(
                        label="Fusion of warped image 0 and image 1",
                        format="png",
                        interactive=False,
                        elem_id="fusion",
                    )
                fusion_mode = gr.Radio(
                    FUSION_MODES, value="blend", label="Fusion mode", elem_id="fusion_mode"
                )
                certainty_image = gr.Image(
                    label="Certainty of the dense warp (over image 0)",
                    format="png",
                    interactive=False,
                    visible=False,
                    elem_id="certainty",
                )
                with gr.Row():
                    alpha = gr.Slider(
                        0.0, 1.0, value=0.5, step=0.05, label="Blend: opacity of image 0"
                    )
                    tile = gr.Slider(8, 256, value=64, step=8, label="Checkerboard: tile (px)")
                with gr.Accordion("Transform", open=False):
                    transform = gr.JSON(label="Transform", elem_id="transform")
                with gr.Row():
                    export_button = gr.Button("Export zip", elem_id="export")
                    to_annotate = gr.Button("Annotate this pair", elem_id="to_annotate")
                    export_file = gr.File(
                        label="Download", interactive=False, elem_id="export_file"
                    )
                with gr.Accordion("3D view (relative pose and triangulated inliers)", open=False):
                    fov = fov_slider("Field of view (deg, horizontal) if no EXIF focal length")
                    view3d_button = gr.Button("Open 3D view", elem_id="view3d")
                    view3d_link = gr.Markdown(elem_id="view3d_link")

    file0.change(handlers.preview, file0, preview0, api_visibility="private")
    file1.change(handlers.preview, file1, preview1, api_visibility="private")
    model.change(model_changed, [model, method], method, api_visibility="private")
    matcher.change(
        matcher_changed, matcher, [matcher_note, resize, match_threshold], api_visibility="private"
    )
    view_inputs = [inliers_only, fusion_mode, alpha, tile]
    outputs = [
        outcome_state,
        info,
        matches_image,
        warped_image,
        fusion_image,
        certainty_image,
        transform,
        export_file,
    ]
    match_button.click(
        handlers.match,
        [
            file0,
            file1,
            matcher,
            resize,
            match_threshold,
            max_matches,
            model,
            method,
            threshold,
            nonrigid,
            prealign,
            *view_inputs,
        ],
        outputs,
        api_name="match",
    ).then(show_certainty, outcome_state, certainty_image, api_visibility="private")
    reestimate_button.click(
        handlers.reestimate,
        [outcome_state, model, method, threshold, nonrigid, *view_inputs],
        outputs,
        api_name="reestimate",
    )
    inliers_only.change(
        handlers.inliers_only,
        [outcome_state, inliers_only],
        matches_image,
        api_visibility="private",
    )
    for control in (fusion_mode, alpha, tile):
        control.change(
            handlers.fusion,
            [outcome_state, fusion_mode, alpha, tile],
            fusion_image,
            api_visibility="private",
        )
    export_button.click(
        handlers.export,
        [outcome_state, export_folder],
        [export_file, export_folder],
        api_name="export",
    )
    view3d_button.click(
        handlers.view3d,
        [outcome_state, fov, viewer_state],
        [view3d_link, viewer_state],
        api_name="view3d",
    )
    return file0, file1, info, to_annotate
