"""The ``matchanything`` command line: one module per command, each with its parser
(``add_parser``) and handler (``run``)."""

from __future__ import annotations

import argparse
import sys

from matchers.imageio import ImageLoadError
from matchers.weights import WeightsError

from . import (
    convert,
    evaluate,
    listing,
    match,
    project,
    serve,
    tracks,
    train,
    view3d,
    weights,
)

COMMANDS = (match, evaluate, serve, view3d, tracks, convert, project, train, listing, weights)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="matchanything",
        description="Universal cross-modality image matching: match a pair, evaluate "
        "matchers, annotate, track, train, serve the app.",
    )
    commands = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_parser(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except (ImageLoadError, WeightsError, ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
