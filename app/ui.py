"""The Gradio app: upload or pick a pair, match, inspect, warp, fuse, export.

Layout and wiring only; the work is done by ``pipeline``, ``views`` and ``export``.
Each user's result lives in that browser session's ``gr.State``.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import gradio as gr

from annotate.store import DEFAULT_DATABASE
from matchers import views
from matchers.export import transform_json
from matchers.geometry import SUPPORTED_METHODS, EstimatorOptions
from matchers.imageio import DEFAULT_MAX_PIXELS, LoadedImage, load_image
from matchers.pipeline import PairOutcome, match_pair, reestimate
from matchers.reconstruction import intrinsics_for, two_view_scene
from matchers.registry import DEFAULT_MATCHER, REGISTRY, MatcherCache
from matchers.rotation import TURNS

from .annotate_tab import add_annotate_tab
from .evaluate_tab import add_evaluate_tab
from .tracks_tab import add_tracks_tab
from .ui_common import (
    close_resource,
    fov_slider,
    matcher_label,
    rotation_search_checkbox,
    user_errors,
    viewer_link,
)
from .viewers import SceneViewer

EXAMPLES_DIR = Path(__file__).resolve().parents[1] / "assets" / "examples"
APP_MODELS = ("affine", "similarity", "homography", "fundamental")
FUSION_MODES = [
    ("Blend", "blend"),
    ("Checkerboard", "checkerboard"),
    ("Difference", "difference"),
    ("False colour", "false_colour"),
    ("Edges", "edges"),
]


def example_pairs(folder: Path = EXAMPLES_DIR) -> list[tuple[str, str, str]]:
    """(label, image0 path, image1 path) of the bundled gallery."""
    manifest = folder / "pairs.json"
    if not manifest.exists():
        return []
    return [
        (p["label"], str(folder / p["image0"]), str(folder / p["image1"]))
        for p in json.loads(manifest.read_text())
    ]


def _remove_folder(folder: str | None) -> None:
    if folder:
        shutil.rmtree(folder, ignore_errors=True)


def build_demo(
    cache: MatcherCache | None = None,
    max_pixels: int = DEFAULT_MAX_PIXELS,
    examples_dir: Path = EXAMPLES_DIR,
    host: str = "127.0.0.1",
    database: Path = DEFAULT_DATABASE,
) -> gr.Blocks:
    """The app. ``cache`` holds built matchers across sessions (one per process); 3D
    views are served by viser on ``host`` (the app's own interface); landmarks are kept
    in the SQLite ``database``."""
    cache = cache or MatcherCache()
    scratch = tempfile.TemporaryDirectory(prefix="matchanything-exports-")

    def load(path: str | None, which: str) -> LoadedImage:
        if not path:
            raise gr.Error(f"Upload image {which} first (or pick an example).")
        return load_image(path, name=Path(path).name, max_pixels=max_pixels)

    @user_errors
    def on_preview(path):
        return None if not path else views.for_display(load(path, "").rgb)

    def render(outcome: PairOutcome, inliers_only, fusion_mode, alpha, tile):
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
    def on_match(
        path0,
        path1,
        matcher,
        resize,
        match_threshold,
        max_matches,
        model,
        method,
        threshold,
        inliers_only,
        fusion_mode,
        alpha,
        tile,
        nonrigid=False,
        rotation_search=False,
        progress=gr.Progress(),
    ):
        progress(0.05, desc="Loading images")
        image0, image1 = load(path0, "0"), load(path1, "1")
        info = REGISTRY[matcher]
        slow = views.slow_warning(info, len(TURNS) if rotation_search else 1)
        if slow:
            gr.Warning(slow)
        progress(0.15, desc=f"Matching with {info.display_name}")
        built = cache.get(
            matcher,
            resize_max=int(resize),
            match_threshold=float(match_threshold),
            max_matches=int(max_matches) or None,
        )
        outcome = match_pair(
            image0,
            image1,
            built,
            matcher,
            EstimatorOptions(model, method, float(threshold)),
            nonrigid=bool(nonrigid),
            progress=lambda fraction, stage: progress(0.15 + 0.7 * fraction, desc=stage),
            rotation_search=bool(rotation_search),
        )
        progress(0.85, desc="Rendering")
        return render(outcome, inliers_only, fusion_mode, alpha, tile)

    @user_errors
    def on_reestimate(
        outcome, model, method, threshold, inliers_only, fusion_mode, alpha, tile, nonrigid=False
    ):
        if outcome is None:
            raise gr.Error("Match a pair first; re-estimating reuses its matches.")
        options = EstimatorOptions(model, method, float(threshold))
        outcome = reestimate(outcome, options, nonrigid=bool(nonrigid))
        return render(outcome, inliers_only, fusion_mode, alpha, tile)

    @user_errors
    def on_inliers_only(outcome, inliers_only):
        return None if outcome is None else views.matches_view(outcome, inliers_only)

    @user_errors
    def on_fusion(outcome, fusion_mode, alpha, tile):
        return None if outcome is None else views.fusion_view(outcome, fusion_mode, alpha, tile)

    @user_errors
    def on_export(outcome, previous_folder):
        if outcome is None:
            raise gr.Error("Match a pair first; there is nothing to export yet.")
        _remove_folder(previous_folder)
        folder = tempfile.mkdtemp(dir=scratch.name)
        stem = f"{Path(outcome.image0.name).stem}__{Path(outcome.image1.name).stem}"
        path = Path(folder) / f"matchanything_{stem}.zip"
        path.write_bytes(views.export_zip(outcome))
        return str(path), folder

    def on_matcher(name):
        info = REGISTRY[name]
        conf = info.default_conf()
        return views.matcher_note(info), conf["resize_max"], conf["match_threshold"]

    def show_certainty(outcome):
        return gr.Image(visible=outcome is not None and outcome.matches.is_dense)

    @user_errors
    def on_view3d(outcome, fov_deg, previous, progress=gr.Progress()):
        if outcome is None:
            raise gr.Error("Match a pair first; the 3D view is built from its matches.")
        progress(0.2, desc="Relative pose and triangulation")
        K0 = intrinsics_for(outcome.image0, None if outcome.image0.focal_35mm else fov_deg)
        K1 = intrinsics_for(outcome.image1, None if outcome.image1.focal_35mm else fov_deg)
        result = two_view_scene(outcome.image0.rgb, outcome.image1.rgb, outcome.matches, K0, K1)
        if not result.success:
            raise gr.Error(f"No 3D interpretation: {result.reason}")
        close_resource(previous)
        viewer = SceneViewer(result.scene, host=host)
        detail = f"{len(result.scene.points)} points, {result.num_inliers} pose inliers"
        return viewer_link(host, viewer.port, detail), viewer

    def on_model(model, method):
        choices = list(SUPPORTED_METHODS[model])
        return gr.Dropdown(choices=choices, value=method if method in choices else "ransac")

    default_conf = REGISTRY[DEFAULT_MATCHER].default_conf()
    with gr.Blocks(
        title="MatchAnything Studio", analytics_enabled=False, delete_cache=(900, 3600)
    ) as demo:
        outcome_state = gr.State(None)
        # Each session's export lives in its own folder inside the app's scratch folder: removed
        # when the session ends or after an hour, and all of it when the app stops.
        export_folder = gr.State(None, time_to_live=3600, delete_callback=_remove_folder)
        viewer_state = gr.State(None, time_to_live=3600, delete_callback=close_resource)
        gr.Markdown("## MatchAnything Studio — cross-modality image matching")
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
                            2000, precision=0, minimum=0, label="Maximum matches (0 = all)"
                        )
                        rotation_search = rotation_search_checkbox("rotation_search")
                    with gr.Accordion("Geometry", open=True):
                        model = gr.Radio(
                            list(APP_MODELS),
                            value="affine",
                            label="Geometric model",
                            elem_id="model",
                        )
                        method = gr.Dropdown(
                            list(SUPPORTED_METHODS["affine"]),
                            value="ransac",
                            label="Robust method",
                            elem_id="method",
                        )
                        threshold = gr.Slider(
                            0.5, 20.0, value=3.0, step=0.5, label="Inlier threshold (px)"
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
                    with gr.Accordion(
                        "3D view (relative pose and triangulated inliers)", open=False
                    ):
                        fov = fov_slider("Field of view (deg, horizontal) if no EXIF focal length")
                        view3d_button = gr.Button("Open 3D view", elem_id="view3d")
                        view3d_link = gr.Markdown(elem_id="view3d_link")

        annotate0, annotate1 = add_annotate_tab(database, cache, scratch.name)
        add_evaluate_tab(database, cache, scratch.name)
        add_tracks_tab(scratch.name, host)

        to_annotate.click(
            lambda a, b: (
                a,
                b,
                "The pair is in the Annotate tab's upload fields: open a "
                "project there and press Add pair.",
            ),
            [file0, file1],
            [annotate0, annotate1, info],
            api_visibility="private",
        )

        file0.change(on_preview, file0, preview0, api_visibility="private")
        file1.change(on_preview, file1, preview1, api_visibility="private")
        model.change(on_model, [model, method], method, api_visibility="private")
        matcher.change(
            on_matcher, matcher, [matcher_note, resize, match_threshold], api_visibility="private"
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
            on_match,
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
                *view_inputs,
                nonrigid,
                rotation_search,
            ],
            outputs,
            api_name="match",
        ).then(show_certainty, outcome_state, certainty_image, api_visibility="private")
        reestimate_button.click(
            on_reestimate,
            [outcome_state, model, method, threshold, *view_inputs, nonrigid],
            outputs,
            api_name="reestimate",
        )
        inliers_only.change(
            on_inliers_only, [outcome_state, inliers_only], matches_image, api_visibility="private"
        )
        for control in (fusion_mode, alpha, tile):
            control.change(
                on_fusion,
                [outcome_state, fusion_mode, alpha, tile],
                fusion_image,
                api_visibility="private",
            )
        export_button.click(
            on_export,
            [outcome_state, export_folder],
            [export_file, export_folder],
            api_name="export",
        )
        view3d_button.click(
            on_view3d,
            [outcome_state, fov, viewer_state],
            [view3d_link, viewer_state],
            api_name="view3d",
        )
    return demo
