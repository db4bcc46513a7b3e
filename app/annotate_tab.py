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
from annotate.session import QA_COLUMNS, AnnotateSession
from annotate.store import LandmarkStore
from matchers.registry import DEFAULT_MATCHER, REGISTRY, MatcherCache
from matchers.settings import MatchSettings

from .ui_common import matcher_label, prealign_radio, user_errors

SAMPLE_DATA = Path(
    os.environ.get("MATCHANYTHING_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
)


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
    """Build the tab inside the current Blocks; returns its two upload fields (the Match
    tab fills them to annotate the pair it shows)."""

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
        """Everything that depends on the session: views, QA table, status."""
        if session.pair_id is None:
            return session, None, None, [], message
        return session, *session.display(store), message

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
                f"Project **{name}** is open; add a pair or pick one.",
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
    def on_pick_pair(session, pair_id):
        with LandmarkStore(database) as store:
            if pair_id is None:
                return (*shown(session, "", store), *annotators_update(store, session))
            message = session.open_pair(store, int(pair_id))
            return (*shown(session, message, store), *annotators_update(store, session))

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

    def on_suggest(session, matcher_name, prealign, progress=gr.Progress()):
        progress(0.1, desc=f"Matching with {REGISTRY[matcher_name].display_name}")
        return edit(
            lambda s, store: s.suggest(
                store,
                cache.get(matcher_name),
                MatchSettings(matcher_name, prealign=prealign),
            )
        )(session)

    def on_row(session, evt: gr.SelectData):
        return edit(lambda s, store: s.select_row(store, evt.index[0]))(session)

    def on_zoom(which):
        def action(session, store, zoom):
            session.set_zoom(which, zoom)
            return f"Image {which} zoomed {zoom:g}x around the last point clicked."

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
            pair = gr.Dropdown(label="Pair", choices=[], elem_id="pair", scale=2)
            with gr.Accordion("Add a pair", open=True):
                with gr.Row():
                    upload0 = gr.File(label="Image 0 (moving)", elem_id="annotate_file0")
                    upload1 = gr.File(label="Image 1 (fixed)", elem_id="annotate_file1")
                pair_name = gr.Textbox(label="Pair name (default: the file names)")
                add_pair_button = gr.Button("Add pair", elem_id="add_pair")
        status = gr.Markdown("Open a project to start.", elem_id="annotate_status")
        views, zooms = [], []
        with gr.Row():
            for which in (0, 1):
                with gr.Column():
                    views.append(
                        gr.Image(
                            label=f"Image {which} — click to place, click a marker to select",
                            interactive=False,
                            format="png",
                            elem_id=f"view{which}",
                        )
                    )
                    zooms.append(gr.Slider(1, 16, value=1, step=1, label=f"Zoom image {which}"))
        view0, view1 = views
        with gr.Row():
            accept_prediction = gr.Button("Accept prediction", elem_id="accept_prediction")
            delete = gr.Button("Delete", elem_id="delete")
            cancel = gr.Button("Cancel", elem_id="cancel")
            undo = gr.Button("Undo", elem_id="undo")
            redo = gr.Button("Redo", elem_id="redo")
        with gr.Row():
            with gr.Column(scale=2):
                table = gr.Dataframe(
                    headers=QA_COLUMNS,
                    interactive=False,
                    elem_id="qa_table",
                    label="Landmarks: leave-one-out residual under the QA model",
                )
                qa_model = gr.Radio(
                    list(ASSIST_MODELS),
                    value="affine",
                    label="QA and prediction model",
                    elem_id="qa_model",
                )
            with gr.Column(scale=1):
                matcher = gr.Dropdown(
                    [(matcher_label(i), n) for n, i in REGISTRY.items()],
                    value=DEFAULT_MATCHER,
                    label="Matcher for suggestions",
                )
                suggest_prealign = prealign_radio("suggest_prealign")
                suggest = gr.Button("Suggest from matcher", elem_id="suggest")
                with gr.Row():
                    accept_suggestion = gr.Button("Accept S1", elem_id="accept_suggestion")
                    reject_suggestion = gr.Button("Reject S1", elem_id="reject_suggestion")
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

        outputs = [session, view0, view1, table, status]
        tab.select(
            lambda s: projects_update(s.project), session, project_name, api_visibility="private"
        )
        private = {"api_visibility": "private"}
        open_button.click(
            on_open_project,
            [session, project_name],
            [session, project_name, pair, view0, view1, table, status],
            **private,
        )
        samples_button.click(on_samples, session, [project_name, status], **private)
        add_pair_button.click(
            on_add_pair,
            [session, upload0, upload1, pair_name],
            [*outputs, pair, first, second],
            **private,
        )
        pair.input(on_pick_pair, [session, pair], [*outputs, first, second], **private)
        for which in (0, 1):
            views[which].select(on_click(which), [session, annotator], outputs, **private)
            zooms[which].release(on_zoom(which), [session, zooms[which]], outputs, **private)
        qa_model.change(on_model, [session, qa_model], outputs, **private)
        for button, method in (
            (accept_prediction, AnnotateSession.accept_prediction),
            (delete, AnnotateSession.delete_selected),
            (accept_suggestion, AnnotateSession.accept_suggestion),
        ):
            button.click(with_name(method), [session, annotator], outputs, **private)
        cancel.click(edit(lambda s, store: s.cancel()), session, outputs, **private)
        undo.click(edit(lambda s, store: s.undo(store)), session, outputs, **private)
        redo.click(edit(lambda s, store: s.redo(store)), session, outputs, **private)
        reject_suggestion.click(
            edit(lambda s, store: s.reject_suggestion()), session, outputs, **private
        )
        suggest.click(on_suggest, [session, matcher, suggest_prealign], outputs, **private)
        table.select(on_row, session, outputs, **private)
        compare.click(on_compare, [session, first, second], comparison, **private)
        export.click(on_export, [session, export_format], exported, **private)
    return upload0, upload1
