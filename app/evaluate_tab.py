"""The Evaluate tab: score matchers on a project's landmarks with the paper's metrics."""

from __future__ import annotations

import tempfile
from pathlib import Path

import gradio as gr
import pandas as pd

from annotate.evaluate import PROJECT_MODELS, project_dataset, project_model
from annotate.store import LandmarkStore
from evaluation.report import write_reports
from evaluation.runner import dataset_settings, evaluate, summarize
from matchers.hub import lacking
from matchers.metrics import THRESHOLDS
from matchers.registry import DEFAULT_MATCHER, REGISTRY, MatcherCache
from matchers.settings import DEFAULT_PREALIGN, MatchSettings

from .ui_common import MATCHING, prealign_radio, reports_errors


def summary_rows(summaries) -> tuple[list[str], list[list]]:
    """Headers and rows: SR and AUC in percent, rTRE after the fit and after B-spline."""
    headers = ["matcher", "pairs"]
    headers += [f"SR@{t}" for t in THRESHOLDS] + [f"AUC@{t}" for t in THRESHOLDS]
    headers += ["rTRE mean", "rTRE median", "rTRE mean (non-rigid)", "s/pair"]
    rows = []
    for s in summaries:
        rtre, nonrigid = s.rtre or {}, s.rtre_nonrigid or {}
        rows.append(
            [s.matcher, s.pairs]
            + [round(100 * s.success[t], 1) for t in THRESHOLDS]
            + [round(100 * s.auc[t], 1) for t in THRESHOLDS]
            + [
                round(rtre["average_of_mean"], 5) if rtre else None,
                round(rtre["average_of_median"], 5) if rtre else None,
                round(nonrigid["average_of_mean"], 5) if nonrigid else None,
                round(s.mean_seconds, 2),
            ]
        )
    return headers, rows


def plural(count: int, noun: str) -> str:
    return f"{count} {noun}{'' if count == 1 else 's'}"


def usable_matchers() -> tuple[list[tuple[str, str]], str]:
    """The checkbox choices (matchers whose weights are in place) and a note naming the
    others with what they lack, '' when every matcher is usable."""
    usable, missing = [], []
    for name, info in REGISTRY.items():
        if info.missing_weights():
            files = " and ".join(f"{f.official} (`{f.name}`)" for f in lacking(name))
            missing.append(f"{info.display_name} lacks {files}")
        else:
            usable.append((f"{info.display_name} ({info.kind})", name))
    if not missing:
        return usable, ""
    return usable, (
        f"Not offered, their weights are not installed: {'; '.join(missing)}. "
        "`matchanything weights download NAME` fetches each file by the name in backticks."
    )


def show_results(plot):
    """The results' widgets, shown once there are results (a run's plot)."""
    shown = plot is not None
    return gr.Dataframe(visible=shown), gr.Image(visible=shown), gr.File(visible=shown)


def add_evaluate_tab(database: Path, cache: MatcherCache, scratch: str) -> None:
    def on_tab():
        """Projects and usable matchers as they are now."""
        usable, missing_note = usable_matchers()
        with LandmarkStore(database) as store:
            projects = store.projects()
        return gr.Dropdown(choices=projects), gr.CheckboxGroup(choices=usable), missing_note

    def on_project(name):
        """The model the project is scored with (an imported data set's)."""
        if not name:
            return gr.skip()
        with LandmarkStore(database) as store:
            return project_model(store, name)

    @reports_errors(lambda message: (None, None, None, message))
    def on_evaluate(
        name,
        matchers,
        model,
        prealign=DEFAULT_PREALIGN,
        progress=gr.Progress(),
        request: gr.Request | None = None,
    ):
        if not name:
            raise gr.Error("Pick a project.")
        if not matchers:
            raise gr.Error("Pick at least one matcher.")
        with LandmarkStore(database) as store:
            dataset = project_dataset(store, name, model)
        results, steps, finished = [], len(matchers) * len(dataset.pairs), 0

        def done(result):
            nonlocal finished
            finished += 1
            progress(finished / steps, desc=f"{result.matcher}: {result.pair}")

        for matcher_name in matchers:
            settings = dataset_settings(MatchSettings(matcher_name, prealign=prealign), dataset)
            results += evaluate(cache.get(matcher_name), settings, dataset, on_pair=done)
        summaries = summarize(results)
        folder = Path(tempfile.mkdtemp(dir=scratch))
        write_reports(results, summaries, folder)
        headers, rows = summary_rows(summaries)
        note = (
            f"{plural(len(dataset.pairs), 'pair')} of **{name}** scored with the {model} "
            f"model ({dataset.protocol} protocol), pre-alignment: {prealign}."
        )
        return (
            pd.DataFrame(rows, columns=headers),
            str(folder / "success_rate.png"),
            [str(folder / "summary.csv"), str(folder / "pairs.csv")],
            note,
        )

    with gr.Tab("Evaluate") as tab:
        gr.Markdown(
            "Score matchers on a project's landmarks: transfer error at the landmarks "
            "(success rate and AUC at 5/10/20 px) and ANHIR rTRE after the fit and after a "
            "non-rigid B-spline registration (affine model), or the epipolar error at the "
            "landmarks (fundamental model, for 3D scenes)."
        )
        with gr.Row():
            project_name = gr.Dropdown(
                label="Project", choices=[], allow_custom_value=True, elem_id="eval_project"
            )
            model = gr.Radio(
                list(PROJECT_MODELS),
                value="affine",
                label="Model (the project's own when it has one)",
                elem_id="eval_model",
            )
        usable, missing_note = usable_matchers()
        matchers = gr.CheckboxGroup(
            usable,
            value=[DEFAULT_MATCHER],
            label="Matchers",
            elem_id="eval_matchers",
        )
        missing = gr.Markdown(missing_note, elem_id="eval_missing")
        prealign = prealign_radio("eval_prealign")
        run = gr.Button("Evaluate", variant="primary", elem_id="evaluate")
        note = gr.Markdown(
            "Pick a project and matchers, then press **Evaluate**.",
            elem_id="eval_note",
            container=True,
        )
        table = gr.Dataframe(interactive=False, visible=False, elem_id="eval_table")
        with gr.Row():
            plot = gr.Image(
                label="Success rate", interactive=False, visible=False, elem_id="eval_plot"
            )
            files = gr.File(
                label="CSV",
                file_count="multiple",
                interactive=False,
                visible=False,
                elem_id="eval_files",
            )
        private = {"api_visibility": "private"}
        tab.select(on_tab, None, [project_name, matchers, missing], **private)
        project_name.change(on_project, project_name, model, **private)
        run.click(
            on_evaluate,
            [project_name, matchers, model, prealign],
            [table, plot, files, note],
            api_name="evaluate_project",
            **MATCHING,
        ).then(show_results, plot, [table, plot, files], **private)
