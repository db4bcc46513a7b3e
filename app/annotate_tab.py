"""The Annotate tab: expert landmarks that become evaluation ground truth.

Layout and wiring only; edits go through ``AnnotateSession`` to the SQLite store, one
transaction per edit, so several annotators can work on one project at once.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import gradio as gr

from annotate import project
from annotate.assist import ASSIST_MODELS
from annotate.session import QA_COLUMNS, ZOOM_DECIMALS, ZOOM_RANGE, AnnotateSession
from annotate.store import LandmarkStore
from matchers.registry import DEFAULT_MATCHER, REGISTRY, MatcherCache
from matchers.settings import MatchSettings

from .annotate_gestures import COMMAND_ID, DONE_JS, GESTURES_HELP, apply_gesture
from .annotate_gestures import INSTALL_JS as GESTURES_JS
from .annotate_keys import INSTALL_JS, shortcuts_markdown
from .ui_common import MATCHING, matcher_choices, prealign_radio, user_errors

SAMPLE_DATA = Path(
    os.environ.get("MATCHANYTHING_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
)

DEFAULT_PROJECT = "matched-pairs"  # where the Match tab's pairs go when no project is open
# Height in CSS pixels of both image views, so that the two views and the controls under them
# line up whatever the images' shapes; each image is fitted inside (clicks map through that).
VIEW_BOX_HEIGHT = 480
# Brings the Annotate tab forward when a pair arrives in its inbox.
SHOW_TAB = """(file) => { if (!file) return [];
  [...document.querySelectorAll('button[role=tab]')]
    .find((b) => b.innerText.trim() === 'Annotate')?.click();
  window.scrollTo(0, 0); return []; }"""


def annotator_name(typed: str, request) -> str:
    """The login name when the app has a login, else the typed name (required)."""
    user = getattr(request, "username", None) if request is not None else None
    name = user or (typed or "").strip()
    if not name:
        raise gr.Error(
            "Enter your name in 'Annotator' first: every landmark records who placed it."
        )
    return name


def add_annotate_tab(database: Path, cache: MatcherCache, scratch: str):
    """Build the tab inside the current Blocks; returns its two hidden inbox fields: a pair
    the Match tab puts there is added to the open (or the default) project and opened."""

    def projects_update(selected=None):
        with LandmarkStore(database) as store:
            names = store.projects()
        return gr.Dropdown(choices=names, value=selected if selected in names else None)

    def pairs_update(store, name, selected=None):
        pairs = [(p.name, p.id) for p in store.pairs(name)] if name else []
        ids = [i for _, i in pairs]
        return gr.Dropdown(choices=pairs, value=selected if selected in ids else None)

    def annotators_update(store, session):
        names = (
            sorted({m.annotator for m in store.landmarks(session.pair_id)})
            if session.pair_id
            else []
        )
        return gr.Dropdown(choices=names), gr.Dropdown(choices=names)

    def shown(session, message, store):
        """Everything that depends on the session: views, QA table, status, zooms."""
        if session.pair_id is None:
            return session, None, None, [], None, message, *session.zoom
        return session, *session.display(store), message, *session.zoom

    def edit(action):
        """A handler that runs ``action(session, store, *args)`` -> message, then redraws."""

        @user_errors  # a refused edit (StoreError) becomes its message in the page
        def handler(session, *args):
            with LandmarkStore(database) as store:
                return shown(session, action(session, store, *args), store)

        return handler

    @user_errors
    def on_open_project(session, name):
        if not name:
            raise gr.Error("Type a project name or pick one.")
        with LandmarkStore(database) as store:
            store.project(name)
            session.project, session.pair_id = name, None
            return (
                session,
                projects_update(name),
                pairs_update(store, name),
                None,
                None,
                [],
                None,
                f"Project **{name}** is open; add a pair or pick one.",
                gr.Accordion(open=not store.pairs(name)),  # a new project: adding comes first
            )

    @user_errors
    def on_samples(session):
        if not SAMPLE_DATA.is_dir():
            raise gr.Error(f"The sample data folder {SAMPLE_DATA} is not on this machine.")
        with LandmarkStore(database) as store:
            counts = project.import_samples(store, SAMPLE_DATA)
        text = ", ".join(f"{name} ({n} pairs)" for name, n in counts.items())
        return projects_update(session.project), f"Sample projects ready: {text}."

    @user_errors
    def on_add_pair(session, file0, file1, name):
        if not session.project:
            raise gr.Error("Open a project first.")
        return *add_and_open(session, file0, file1, name), gr.Accordion(open=False)

    def add_and_open(session, file0, file1, name):
        if not file0 or not file1:
            raise gr.Error("Upload both images of the pair.")
        with LandmarkStore(database) as store:
            ids = [project.import_image(store, f, keep_copy=True) for f in (file0, file1)]
            name = (name or "").strip() or f"{Path(file0).stem}->{Path(file1).stem}"
            pair_id = store.add_pair(session.project, name, *ids)
            message = session.open_pair(store, pair_id)
            return (
                *shown(session, message, store),
                pairs_update(store, session.project, pair_id),
                *annotators_update(store, session),
            )

    @user_errors
    def on_sent_pair(session, file0, file1):
        """A pair the Match tab sent: added to the open project (or the default one) and
        opened; the inbox emptied so the same pair can be sent again."""
        if not file0 or not file1:
            return (gr.skip(),) * 14
        session.project = session.project or DEFAULT_PROJECT
        shown_pair = add_and_open(session, file0, file1, "")
        return *shown_pair, projects_update(session.project), None, None

    @user_errors
    def on_pick_pair(session, pair_id):
        with LandmarkStore(database) as store:
            if pair_id is None:
                return (*shown(session, "", store), *annotators_update(store, session))
            message = session.open_pair(store, int(pair_id))
            return (*shown(session, message, store), *annotators_update(store, session))

    @user_errors
    def on_next_pair(session):
        with LandmarkStore(database) as store:
            message = session.open_next_pair(store)
            return (
                *shown(session, message, store),
                pairs_update(store, session.project, session.pair_id),
                *annotators_update(store, session),
            )

    def on_click(which):
        def clicked(session, typed, evt: gr.SelectData, request: gr.Request):
            u, v = evt.index
            name = annotator_name(typed, request)
            return edit(lambda s, store: s.click(store, which, u, v, name))(session)

        return clicked

    def with_name(method):
        def run(session, typed, request: gr.Request):
            name = annotator_name(typed, request)
            return edit(lambda s, store: method(s, store, name))(session)

        return run

    def on_busy(matcher_name):
        """The suggestion buttons off while the matcher runs; what runs, in the status."""
        name = REGISTRY[matcher_name].display_name
        off = [gr.Button(interactive=False)] * len(suggestion_buttons)
        return *off, f"⏳ Matching with {name} for suggestions…"

    def on_suggest(session, matcher_name, prealign, progress=gr.Progress()):
        progress(0.1, desc=f"Matching with {REGISTRY[matcher_name].display_name}")
        return edit(
            lambda s, store: s.suggest(
                store,
                cache.get(matcher_name),
                MatchSettings(matcher_name, prealign=prealign),
            )
        )(session)

    def on_accept_picked(session, typed, chosen, request: gr.Request):
        name = annotator_name(typed, request)
        return edit(lambda s, store: s.accept_suggestions(store, name, chosen))(session)

    def picks_update(session):
        labels = [f"S{k + 1}" for k in range(len(session.suggestions))]
        return gr.CheckboxGroup(choices=labels, value=labels)

    def on_row(session, evt: gr.SelectData):
        return edit(lambda s, store: s.select_row(store, evt.index[0]))(session)

    def on_zoom(which):
        return edit(lambda session, store, zoom: session.zoom_to(which, zoom))

    def on_contrast(which):
        def action(session, store, level, window):
            session.set_contrast(which, level, window)
            return f"Image {which} shown with level {level:g}, window {window:g}."

        return edit(action)

    def on_model(session, model):
        def action(s, store):
            s.qa_model = model
            return f"QA and predictions now use the {model} model."

        return edit(action)(session)

    @user_errors
    def on_compare(session, first, second):
        if session.pair_id is None or not first or not second:
            raise gr.Error("Open a pair and pick two annotators.")
        with LandmarkStore(database) as store:
            return session.compare(store, first, second)

    @user_errors
    def on_export(session, fmt):
        if session.pair_id is None:
            raise gr.Error("Open a pair first.")
        folder = Path(tempfile.mkdtemp(dir=scratch))
        with LandmarkStore(database) as store:
            return [str(p) for p in project.export_pair(store, session.pair_id, folder, fmt)]

    with gr.Tab("Annotate") as tab:
        session = gr.State(AnnotateSession())
        with gr.Row():
            annotator = gr.Textbox(
                label="Annotator (your login name when the app has a login)",
                elem_id="annotator",
                scale=1,
            )
            project_name = gr.Dropdown(
                label="Project (type a new name to create one)",
                choices=[],
                allow_custom_value=True,
                elem_id="project",
                scale=2,
            )
            open_button = gr.Button("Open project", elem_id="open_project", scale=0)
            samples_button = gr.Button(
                "Import sample projects", scale=0, visible=SAMPLE_DATA.is_dir(), elem_id="samples"
            )
        with gr.Row():
            with gr.Column(scale=2):
                pair = gr.Dropdown(label="Pair", choices=[], elem_id="pair")
                next_pair = gr.Button("Next pair", elem_id="next_pair")
            # Closed unless adding, so that the views of an open pair are on the first screen.
            with gr.Accordion("Add a pair", open=False) as adding:
                with gr.Row():
                    upload0 = gr.File(label="Image 0 (moving)", elem_id="annotate_file0")
                    upload1 = gr.File(label="Image 1 (fixed)", elem_id="annotate_file1")
                pair_name = gr.Textbox(label="Pair name (default: the file names)")
                add_pair_button = gr.Button("Add pair", elem_id="add_pair")
        status = gr.Markdown("Open a project to start.", elem_id="annotate_status")
        views, zooms, contrasts = [], [], []
        with gr.Row():
            for which in (0, 1):
                with gr.Column():
                    views.append(
                        gr.Image(
                            label=f"Image {which} — click to place, click a marker to select; "
                            "wheel to zoom, drag to pan",
                            interactive=False,
                            format="png",
                            height=VIEW_BOX_HEIGHT,
                            elem_id=f"view{which}",
                        )
                    )
                    zooms.append(
                        gr.Slider(
                            *ZOOM_RANGE,
                            value=1,
                            step=10**-ZOOM_DECIMALS,
                            label=f"Zoom image {which}",
                        )
                    )
                    with gr.Accordion(f"Contrast of image {which} (display only)", open=False):
                        with gr.Row():
                            contrasts.append(
                                [
                                    gr.Slider(0, 255, value=127.5, step=0.5, label="Level"),
                                    gr.Slider(1, 255, value=255, step=1, label="Window"),
                                ]
                            )
        view0, view1 = views
        with gr.Row():
            accept_prediction = gr.Button("Accept prediction", elem_id="accept_prediction")
            delete = gr.Button("Delete", elem_id="delete")
            cancel = gr.Button("Cancel", elem_id="cancel")
            undo = gr.Button("Undo", elem_id="undo")
            redo = gr.Button("Redo", elem_id="redo")
        gr.Markdown(f"{shortcuts_markdown()} {GESTURES_HELP}", elem_id="shortcuts")
        gesture = gr.Textbox(visible="hidden", elem_id=COMMAND_ID)  # mouse on the views, from JS
        with gr.Row():
            with gr.Column(scale=2):
                table = gr.Dataframe(
                    headers=QA_COLUMNS,
                    interactive=False,
                    wrap=True,  # an imported file's name as annotator wraps instead of being cut
                    column_widths=["5%", "8%", "8%", "8%", "8%", "12%", "11%", "40%"],
                    elem_id="qa_table",
                    label="Landmarks: leave-one-out residual under the QA model",
                )
                qa_model = gr.Radio(
                    list(ASSIST_MODELS),
                    value="affine",
                    label="QA and prediction model",
                    elem_id="qa_model",
                )
                overlay = gr.Image(
                    label="Live fit: image 0 warped by the landmarks' QA model, half over "
                    "image 1 (from 3 landmarks, 4 for a homography)",
                    interactive=False,
                    format="jpeg",
                    elem_id="fit_overlay",
                )
            with gr.Column(scale=1):
                matcher = gr.Dropdown(
                    matcher_choices(),
                    value=DEFAULT_MATCHER,
                    label="Matcher for suggestions",
                    elem_id="suggest_matcher",
                )
                suggest_prealign = prealign_radio("suggest_prealign")
                suggest = gr.Button("Suggest from matcher", elem_id="suggest")
                with gr.Row():
                    accept_suggestion = gr.Button("Accept S1", elem_id="accept_suggestion")
                    reject_suggestion = gr.Button("Reject S1", elem_id="reject_suggestion")
                picks = gr.CheckboxGroup(
                    [], label="Suggestions to accept (untick the wrong ones)", elem_id="picks"
                )
                accept_picked = gr.Button("Accept ticked suggestions", elem_id="accept_picked")
                with gr.Accordion("Compare annotators", open=False):
                    first = gr.Dropdown(label="Annotator A", choices=[])
                    second = gr.Dropdown(label="Annotator B", choices=[])
                    compare = gr.Button("Compare")
                    comparison = gr.Markdown()
                export_format = gr.Radio(
                    list(project.EXPORT_FORMATS),
                    value="anhir",
                    label="Export format",
                    elem_id="export_format",
                )
                export = gr.Button("Export landmarks", elem_id="export_landmarks")
                exported = gr.File(
                    label="Exported files",
                    file_count="multiple",
                    interactive=False,
                    elem_id="exported",
                )

        outputs = [session, view0, view1, table, overlay, status, *zooms]
        tab.select(
            lambda s: projects_update(s.project), session, project_name, api_visibility="private"
        )
        tab.select(None, js=INSTALL_JS, api_visibility="private")
        tab.select(None, js=GESTURES_JS, api_visibility="private")
        private = {"api_visibility": "private"}
        changed = []  # events that change the suggestions, and so the ticks
        opened = open_button.click(
            on_open_project,
            [session, project_name],
            [session, project_name, pair, view0, view1, table, overlay, status, adding],
            **private,
        )
        samples_button.click(on_samples, session, [project_name, status], **private)
        added = add_pair_button.click(
            on_add_pair,
            [session, upload0, upload1, pair_name],
            [*outputs, pair, first, second, adding],
            **private,
        )
        inbox = [gr.File(visible=False) for _ in (0, 1)]  # a pair the Match tab sends
        sent = (
            inbox[1]
            .change(None, inbox[1], js=SHOW_TAB, **private)
            .then(
                on_sent_pair,
                [session, *inbox],
                [*outputs, pair, first, second, project_name, *inbox],
                **private,
            )
        )
        changed += [opened, added, sent]
        changed.append(
            pair.input(on_pick_pair, [session, pair], [*outputs, first, second], **private)
        )
        changed.append(
            next_pair.click(on_next_pair, session, [*outputs, pair, first, second], **private)
        )
        for which in (0, 1):
            views[which].select(on_click(which), [session, annotator], outputs, **private)
            zooms[which].release(on_zoom(which), [session, zooms[which]], outputs, **private)
            gr.on(
                [slider.input for slider in contrasts[which]],  # dragged or typed
                on_contrast(which),
                [session, *contrasts[which]],
                outputs,
                trigger_mode="always_last",  # a drag redraws for its latest value
                show_progress="hidden",
                **private,
            )
        gesture.change(
            edit(lambda s, store, command: apply_gesture(s, command)),
            [session, gesture],
            outputs,
            show_progress="hidden",
            **private,
        ).then(None, js=DONE_JS, **private)
        qa_model.change(on_model, [session, qa_model], outputs, **private)
        for button, method in (
            (accept_prediction, AnnotateSession.accept_prediction),
            (delete, AnnotateSession.delete_selected),
            (accept_suggestion, AnnotateSession.accept_suggestion),
        ):
            changed.append(
                button.click(with_name(method), [session, annotator], outputs, **private)
            )
        cancel.click(edit(lambda s, store: s.cancel()), session, outputs, **private)
        undo.click(edit(lambda s, store: s.undo(store)), session, outputs, **private)
        redo.click(edit(lambda s, store: s.redo(store)), session, outputs, **private)
        changed.append(
            reject_suggestion.click(
                edit(lambda s, store: s.reject_suggestion()), session, outputs, **private
            )
        )
        changed.append(
            accept_picked.click(on_accept_picked, [session, annotator, picks], outputs, **private)
        )
        suggestion_buttons = [suggest, accept_suggestion, reject_suggestion, accept_picked]
        suggested = suggest.click(on_busy, matcher, [*suggestion_buttons, status], **private).then(
            on_suggest,
            [session, matcher, suggest_prealign],
            outputs,
            show_progress="minimal",  # the views stay on screen, the progress in the status
            show_progress_on=status,
            **private,
            **MATCHING,
        )
        suggested.then(
            lambda: [gr.Button(interactive=True)] * len(suggestion_buttons),
            None,
            suggestion_buttons,
            **private,
        )
        for event in [*changed, suggested]:
            event.then(picks_update, session, picks, **private)
        table.select(on_row, session, outputs, **private)
        compare.click(on_compare, [session, first, second], comparison, **private)
        export.click(on_export, [session, export_format], exported, **private)
    return tuple(inbox)
