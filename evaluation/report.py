"""Tables, CSV files and success-rate plots of evaluation results."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np

from matchers.metrics import THRESHOLDS

from .runner import PairResult, Summary


def format_table(summaries: Sequence[Summary], thresholds=THRESHOLDS) -> str:
    """A fixed-width table: one row per (dataset, matcher), SR and AUC in percent."""
    headers = ["dataset", "matcher", "pairs"]
    headers += [f"SR@{t}" for t in thresholds] + [f"AUC@{t}" for t in thresholds] + ["s/pair"]
    rows = [
        [s.dataset, s.matcher, str(s.pairs)]
        + [f"{100 * s.success[t]:.1f}" for t in thresholds]
        + [f"{100 * s.auc[t]:.1f}" for t in thresholds]
        + [f"{s.mean_seconds:.2f}"]
        for s in summaries
    ]
    widths = [max(len(row[i]) for row in [headers, *rows]) for i in range(len(headers))]
    lines = [
        "  ".join(
            cell.ljust(w) if i < 2 else cell.rjust(w)
            for i, (cell, w) in enumerate(zip(row, widths, strict=True))
        )
        for row in [headers, *rows]
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    rtre = [s for s in summaries if s.rtre]
    if rtre:
        lines.append("")
        lines.append("ANHIR rTRE (landmark error / target diagonal), fit | non-rigid B-spline:")
        for s in rtre:
            values = ", ".join(f"{key} {value:.4f}" for key, value in s.rtre.items())
            lines.append(f"  {s.dataset} / {s.matcher}: {values}")
            if s.rtre_nonrigid:
                values = ", ".join(f"{k} {v:.4f}" for k, v in s.rtre_nonrigid.items())
                lines.append(f"  {' ' * len(s.dataset + s.matcher)}  non-rigid: {values}")
    return "\n".join(lines)


def write_pairs_csv(results: Sequence[PairResult], path: Path) -> None:
    """One row per pair: matches, inliers (and by chance), error, rTRE, time, why a fit
    failed."""
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(
            [
                "dataset",
                "pair",
                "matcher",
                "num_matches",
                "num_inliers",
                "chance_inliers",
                "error_px",
                "rtre_mean",
                "rtre_median",
                "rtre_nonrigid_mean",
                "rtre_nonrigid_median",
                "seconds",
                "reason",
            ]
        )
        for r in results:
            writer.writerow(
                [
                    r.dataset,
                    r.pair,
                    r.matcher,
                    r.num_matches,
                    r.num_inliers,
                    r.chance_inliers,
                    f"{r.error:.4f}",
                    "" if r.rtre is None else f"{r.rtre['mean']:.6f}",
                    "" if r.rtre is None else f"{r.rtre['median']:.6f}",
                    "" if r.rtre_nonrigid is None else f"{r.rtre_nonrigid['mean']:.6f}",
                    "" if r.rtre_nonrigid is None else f"{r.rtre_nonrigid['median']:.6f}",
                    f"{r.seconds:.3f}",
                    r.reason,
                ]
            )


def write_summary_csv(summaries: Sequence[Summary], path: Path, thresholds=THRESHOLDS) -> None:
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        rtre_keys = sorted({key for s in summaries if s.rtre for key in s.rtre})
        writer.writerow(
            [
                "dataset",
                "matcher",
                "pairs",
                *[f"SR@{t}" for t in thresholds],
                *[f"AUC@{t}" for t in thresholds],
                *[f"rTRE_{k}" for k in rtre_keys],
                *[f"rTRE_nonrigid_{k}" for k in rtre_keys],
                "mean_seconds",
            ]
        )
        for s in summaries:
            row = asdict(s)
            writer.writerow(
                [
                    s.dataset,
                    s.matcher,
                    s.pairs,
                    *[f"{s.success[t]:.4f}" for t in thresholds],
                    *[f"{s.auc[t]:.4f}" for t in thresholds],
                    *[f"{row['rtre'][k]:.6f}" if s.rtre else "" for k in rtre_keys],
                    *[
                        f"{row['rtre_nonrigid'][k]:.6f}" if s.rtre_nonrigid else ""
                        for k in rtre_keys
                    ],
                    f"{s.mean_seconds:.3f}",
                ]
            )


def plot_success_rates(results: Sequence[PairResult], path: Path, max_threshold: float = 30.0):
    """Success rate vs error threshold, one panel per dataset, one line per matcher."""
    from matplotlib.figure import Figure  # no pyplot: no global state, safe in a server

    datasets = list(dict.fromkeys(r.dataset for r in results))
    columns = min(3, len(datasets))
    rows = -(-len(datasets) // columns)
    figure = Figure(figsize=(4.2 * columns, 3.2 * rows))
    axes = figure.subplots(rows, columns, squeeze=False)
    thresholds = np.linspace(0, max_threshold, 301)
    for axis, dataset in zip(axes.flat, datasets, strict=False):
        for matcher in dict.fromkeys(r.matcher for r in results if r.dataset == dataset):
            errors = np.array(
                [r.error for r in results if r.dataset == dataset and r.matcher == matcher]
            )
            axis.plot(thresholds, [100 * np.mean(errors < t) for t in thresholds], label=matcher)
        axis.set_title(dataset, fontsize=10)
        axis.set_xlabel("error threshold (px)")
        axis.set_ylabel("success rate (%)")
        axis.set_ylim(-2, 102)
        axis.grid(alpha=0.3)
        axis.legend(fontsize=8)
    for axis in list(axes.flat)[len(datasets) :]:
        axis.set_visible(False)
    figure.tight_layout()
    figure.savefig(path, dpi=110)


REPORT_FILES = ("pairs.csv", "summary.csv", "success_rate.png")


def write_reports(results: Sequence[PairResult], summaries: Sequence[Summary], folder: Path):
    """Per-pair CSV, summary CSV and success-rate plot (REPORT_FILES) into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    write_pairs_csv(results, folder / "pairs.csv")
    write_summary_csv(summaries, folder / "summary.csv")
    plot_success_rates(results, folder / "success_rate.png")
