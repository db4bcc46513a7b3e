"""The Evaluate tab: score matchers on a project's landmarks with the paper's metrics."""

from __future__ import annotations

import tempfile
from pathlib import Path

import gradio as gr
import pandas as pd

from annotate.evaluate import PROJECT_MODELS, project_dataset
from annotate.store import LandmarkStore
from evaluation.report import write_reports
from evaluation.runner import dataset_settings, evaluate, summarize
from matchers.metrics import THRESHOLDS
from matchers.registry import DEFAULT_MATCHER, REGISTRY, MatcherCache
from matchers.settings import DEFAULT_PREALIGN, MatchSettings

from .ui_common import matcher_label, prealign_radio, user_errors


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


def add_evaluate_tab(database: Path, cache: MatcherCache, scratch: str) -> None:
    def on_projects():
        with LandmarkStore(database) as store:
            return gr.Dropdown(choices=store.projects())

    @user_errors
    def on_evaluate(name, matchers, model, prealign=DEFAULT_PREALIGN, progress=gr.Progress()):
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
            f"{len(dataset.pairs)} pairs of **{name}** scored with the {model} model "
            f"({dataset.protocol} protocol), pre-alignment: {prealign}."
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
                list(PROJECT_MODELS), value="affine", label="Model", elem_id="eval_model"
            )
        matchers = gr.CheckboxGroup(
            [(matcher_label(i), n) for n, i in REGISTRY.items()],
            value=[DEFAULT_MATCHER],
            label="Matchers",
            elem_id="eval_matchers",
        )
        prealign = prealign_radio("eval_prealign")
        run = gr.Button("Evaluate", variant="primary", elem_id="evaluate")
        note = gr.Markdown(elem_id="eval_note")
        table = gr.Dataframe(interactive=False, elem_id="eval_table")
        with gr.Row():
            plot = gr.Image(label="Success rate", interactive=False, elem_id="eval_plot")
            files = gr.File(
                label="CSV", file_count="multiple", interactive=False, elem_id="eval_files"
            )
        tab.select(on_projects, None, project_name, api_visibility="private")
        run.click(
            on_evaluate,
            [project_name, matchers, model, prealign],
            [table, plot, files, note],
            api_name="evaluate_project",
        )
