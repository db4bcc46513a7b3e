"""The Match tab: upload or pick a pair, match, inspect, warp, fuse, export.

``add_match_tab`` lays the widgets out and wires them to ``MatchHandlers``
(``match_handlers``). The registration comes first: at 1280x720 the status, the summary
and the fusion and warp fill the first screen, the matches come below. The public
``/match``, ``/reestimate``, ``/export`` and ``/view3d`` endpoints take named parameters
(the handlers' parameter names); the status box is the page's, fed through a state.
"""

from __future__ import annotations

import json
from pathlib import Path

import gradio as gr

from matchers import views
from matchers.geometry import SUPPORTED_METHODS
from matchers.imageio import load_image
from matchers.registry import DEFAULT_MATCHER, REGISTRY

from .match_handlers import (
    APP_MAX_MATCHES,
    ESTIMATOR,
    MatchHandlers,
    download_weights,
    lacks_weights,
    matcher_changed,
    remove_folder,
    show_certainty,
    show_fusion_controls,
    show_status,
)
from .ui_common import MATCHING, close_resource, fov_slider, matcher_choices, prealign_radio

EXAMPLES_DIR = Path(__file__).resolve().parents[1] / "assets" / "examples"
APP_MODELS = ("affine", "similarity", "homography", "fundamental")
FUSION_MODES = [
    ("Blend", "blend"),
    ("Checkerboard", "checkerboard"),
    ("Difference", "difference"),
    ("False colour", "false_colour"),
    ("Edges", "edges"),
]
READY = "Upload two images or pick an example, then press **Match**."
RESULT_HEIGHT = 300  # px of the fusion and warp, so both fit the first screen at 720 px


def example_pairs(folder: Path = EXAMPLES_DIR) -> list[tuple[str, str, str]]:
    """(label, image0 path, image1 path) of the bundled gallery."""
    manifest = folder / "pairs.json"
    if not manifest.exists():
        return []
    return [
        (p["label"], str(folder / p["image0"]), str(folder / p["image1"]))
        for p in json.loads(manifest.read_text())
    ]


def example_gallery(pairs: list[tuple[str, str, str]]) -> gr.Gallery:
    """Thumbnails of the example pairs (both images side by side), captioned by kind."""
    thumbnails = [
        (views.pair_thumbnail(load_image(p0).rgb, load_image(p1).rgb), label)
        for label, p0, p1 in pairs
    ]
    return gr.Gallery(
        thumbnails,
        label="Examples (click one to load the pair)",
        columns=3,
        height="auto",
        object_fit="contain",
        allow_preview=False,
        elem_id="examples",
    )


def add_match_tab(
    handlers: MatchHandlers, examples_dir: Path = EXAMPLES_DIR
) -> tuple[gr.File, gr.File, gr.Markdown, gr.Button]:
    """Build the tab inside the current Blocks; returns its two file fields, its status box
    and its *Annotate this pair* button, which the app wires to the Annotate tab."""
    default_conf = REGISTRY[DEFAULT_MATCHER].default_conf()
    outcome_state = gr.State(None)
    status_state = gr.State("")  # a handler's status line, shown by ``show_status``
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
                        label="Image 0", interactive=False, height=160, elem_id="preview0"
                    )
                    preview1 = gr.Image(
                        label="Image 1", interactive=False, height=160, elem_id="preview1"
                    )
                with gr.Row():
                    match_button = gr.Button("Match", variant="primary", scale=3, elem_id="match")
                    cancel_button = gr.Button(
                        "Cancel", variant="stop", scale=1, min_width=80, elem_id="cancel_match"
                    )
                pairs = example_pairs(examples_dir)
                gallery = example_gallery(pairs) if pairs else None
                with gr.Accordion("Matching (a change needs a new Match)", open=True):
                    matcher = gr.Dropdown(
                        matcher_choices(),
                        value=DEFAULT_MATCHER,
                        label="Matcher",
                        elem_id="matcher",
                    )
                    matcher_note = gr.Markdown(
                        REGISTRY[DEFAULT_MATCHER].description, elem_id="matcher_note"
                    )
                    download = gr.Button(
                        "Download weights",
                        visible=lacks_weights(DEFAULT_MATCHER),
                        size="sm",
                        elem_id="download_weights",
                    )
                    resize = gr.Slider(
                        256,
                        2560,
                        value=default_conf["resize_max"],
                        step=32,
                        label="Matching resolution (longest edge, px)",
                        elem_id="resize",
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
                with gr.Accordion("Geometry (re-fits at once)", open=True):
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
                        elem_id="threshold",
                    )
                    nonrigid = gr.Checkbox(
                        False,
                        label="Non-rigid warp: B-spline deformation on top of the affine "
                        "(tissue sections)",
                        elem_id="nonrigid",
                    )
            with gr.Column(scale=3):
                status = gr.Markdown(READY, elem_id="status", container=True)
                info = gr.Markdown(label="Summary", elem_id="info", line_breaks=True)
                with gr.Row():
                    fusion_image = gr.Image(
                        label="Fusion of warped image 0 and image 1",
                        format="jpeg",  # display only (exports are PNG); fast to re-send
                        interactive=False,
                        height=RESULT_HEIGHT,
                        elem_id="fusion",
                    )
                    warped_image = gr.Image(
                        label="Image 0 warped onto image 1",
                        format="jpeg",  # display only (exports are PNG); fast to re-send
                        interactive=False,
                        height=RESULT_HEIGHT,
                        elem_id="warped",
                    )
                with gr.Column(elem_id="fusion_controls") as fusion_controls:
                    fusion_mode = gr.Radio(
                        FUSION_MODES, value="blend", label="Fusion mode", elem_id="fusion_mode"
                    )
                    with gr.Row():
                        alpha = gr.Slider(
                            0.0, 1.0, value=0.5, step=0.05, label="Blend: opacity of image 0"
                        )
                        tile = gr.Slider(8, 256, value=64, step=8, label="Checkerboard: tile (px)")
                inliers_only = gr.Checkbox(False, label="Inliers only", elem_id="inliers_only")
                matches_image = gr.Image(
                    label=f"Matches, coloured by confidence (at most {views.MATCHES_DRAWN} drawn)",
                    format="png",
                    interactive=False,
                    elem_id="matches",
                )
                certainty_image = gr.Image(
                    label="Certainty of the dense warp (over image 0)",
                    format="png",
                    interactive=False,
                    visible=False,
                    elem_id="certainty",
                )
                with gr.Accordion("Transform (raw)", open=False):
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

    private = {"api_visibility": "private"}

    def then_status(event):
        return event.then(show_status, status_state, status, **private)

    for which, file, preview in (("0", file0, preview0), ("1", file1, preview1)):
        then_status(
            file.change(
                handlers.preview,
                [file, gr.State(which), outcome_state],
                [status_state, preview],
                **private,
            )
        )
    if gallery is not None:

        def pick_example(evt: gr.SelectData):
            _, path0, path1 = pairs[evt.index]
            return path0, path1

        gallery.select(pick_example, None, [file0, file1], **private)

    matching = [
        outcome_state,
        matcher,
        resize,
        match_threshold,
        max_matches,
        prealign,
        file0,
        file1,
    ]
    then_status(
        matcher.change(
            matcher_changed, matcher, [matcher_note, resize, match_threshold, download], **private
        ).then(handlers.flag_stale, matching, status_state, **private)
    )
    download.click(download_weights, matcher, [status, matcher, matcher_note, download], **private)
    then_status(
        gr.on(
            [resize.release, match_threshold.release, max_matches.input, prealign.input],
            handlers.flag_stale,
            matching,
            status_state,
            trigger_mode="always_last",  # a change made during the check is checked after it
            **private,
        )
    )
    view_inputs = [inliers_only, fusion_mode, alpha, tile]
    results = [
        outcome_state,
        status_state,
        info,
        matches_image,
        warped_image,
        fusion_image,
        certainty_image,
        transform,
        export_file,
    ]
    match_button.click(handlers.starting, [matcher, prealign], status, **private).then(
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
        results,
        api_name="match",
        **MATCHING,
    ).then(show_certainty, outcome_state, certainty_image, **private).then(
        show_fusion_controls, outcome_state, fusion_controls, **private
    ).then(show_status, status_state, status, **private)

    cancel_button.click(handlers.cancel, None, status, concurrency_limit=None, **private)

    # The fit settings re-fit the shown matches at once; a stale result stays flagged.
    refit_inputs = [outcome_state, model, method, threshold, nonrigid, *view_inputs]

    def refitted(event):  # the re-fit's status, or its error's, unless the result is stale
        event.then(handlers.refit_status, [status_state, *matching], status, **private).then(
            show_fusion_controls, outcome_state, fusion_controls, **private
        )

    refitted(
        gr.on(
            [method.input, threshold.change, nonrigid.input],
            handlers.reestimate,
            refit_inputs,
            results,
            api_name="reestimate",
            trigger_mode="always_last",  # a dragged slider re-fits for its last value
        )
    )
    refitted(model.input(handlers.reestimate_model, refit_inputs, [method, *results], **private))
    then_status(
        inliers_only.change(
            handlers.inliers_only,
            [outcome_state, inliers_only],
            [status_state, matches_image],
            **private,
        )
    )
    for control, api in ((fusion_mode, {"api_name": "fusion"}), (alpha, private), (tile, private)):
        then_status(
            control.change(
                handlers.fusion,
                [outcome_state, fusion_mode, alpha, tile],
                [status_state, fusion_image],
                **api,
            )
        )
    then_status(
        export_button.click(
            handlers.export,
            [outcome_state, export_folder],
            [status_state, export_file, export_folder],
            api_name="export",
        )
    )
    then_status(
        view3d_button.click(
            handlers.view3d,
            [outcome_state, fov, viewer_state],
            [status_state, view3d_link, viewer_state],
            api_name="view3d",
        )
    )
    return file0, file1, status, to_annotate
