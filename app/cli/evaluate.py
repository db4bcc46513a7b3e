"""``matchanything eval``: score matchers on datasets or annotation projects with the
paper's protocol."""

from __future__ import annotations

import sys
from pathlib import Path

from annotate.store import DEFAULT_DATABASE
from matchers.registry import DEFAULT_MATCHER, create_matcher

from .common import (
    add_device_option,
    add_estimator_options,
    add_matcher_options,
    device_options,
    resolved_device,
    settings_from_args,
)


def add_parser(commands) -> None:
    evaluate = commands.add_parser(
        "eval", help="score matchers on datasets with the paper's protocol"
    )
    evaluate.add_argument(
        "datasets",
        type=Path,
        nargs="*",
        help="dataset folders (SRIF category, Harvard set, BIRL, Oxford, WxBS) or parents",
    )
    evaluate.add_argument(
        "--project", action="append", help="an annotation project's landmarks as ground truth"
    )
    evaluate.add_argument(
        "--db", type=Path, default=DEFAULT_DATABASE, help="the annotation database (--project)"
    )
    add_matcher_options(evaluate, multiple=True)
    add_device_option(evaluate)
    add_estimator_options(evaluate, "default: the dataset's")
    evaluate.add_argument("--pairs", help="1-based pair positions, e.g. 1-10 (default: all)")
    evaluate.add_argument("--seed", type=int, default=0, help="seed of synthetic warps (Harvard)")
    evaluate.add_argument(
        "--out",
        type=Path,
        default=Path("matchanything_eval"),
        help="folder for pairs.csv, summary.csv, success_rate.png",
    )
    evaluate.set_defaults(run=run)


def run(args) -> int:
    from tqdm import tqdm

    from evaluation.datasets import discover, parse_positions
    from evaluation.report import REPORT_FILES, format_table, write_reports
    from evaluation.runner import dataset_settings, evaluate, summarize

    device = resolved_device(args)
    positions = parse_positions(args.pairs)
    datasets = [d for path in args.datasets for d in discover(path, args.seed)]
    if args.project:
        from annotate.evaluate import project_dataset
        from annotate.store import LandmarkStore

        if not args.db.is_file():
            print(f"error: no annotation database at {args.db}", file=sys.stderr)
            return 2
        with LandmarkStore(args.db) as store:
            datasets += [project_dataset(store, p, args.model or "affine") for p in args.project]
    datasets = [d.select(positions) for d in datasets]
    datasets = [d for d in datasets if d.pairs]
    if not datasets:
        sources = [*map(str, args.datasets), *(f"project {p}" for p in args.project or [])]
        print(
            "error: no dataset with pairs found in " + (", ".join(sources) or "(none given)"),
            file=sys.stderr,
        )
        return 2
    results = []
    for name in args.matcher or [DEFAULT_MATCHER]:
        settings = settings_from_args(args, matcher=name)
        matcher = create_matcher(name, **settings.matcher_options, **device_options(name, device))
        for dataset in datasets:
            with tqdm(
                total=len(dataset.pairs),
                desc=f"{name} on {dataset.name}",
                leave=False,
                file=sys.stderr,
            ) as bar:
                results += evaluate(
                    matcher,
                    dataset_settings(settings, dataset, args.model),
                    dataset,
                    on_pair=lambda _: bar.update(),
                )
    summaries = summarize(results)
    print(format_table(summaries))
    write_reports(results, summaries, args.out)
    print(f"\nwrote {', '.join(REPORT_FILES)} to {args.out}")
    return 0
