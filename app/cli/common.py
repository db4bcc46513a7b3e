"""Options several commands share, and the one function that turns them into settings."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path

import numpy as np

from matchers.devices import DEVICES, DeviceError, resolve_device
from matchers.geometry import MODELS, SUPPORTED_METHODS, EstimatorOptions
from matchers.registry import DEFAULT_MATCHER, REGISTRY
from matchers.settings import PREALIGNMENTS, MatchSettings

ESTIMATOR = EstimatorOptions()  # the defaults of the fit options


def intrinsics(text: str | None) -> np.ndarray | None:
    if text is None:
        return None
    try:
        fx, fy, cx, cy = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"intrinsics must be fx,fy,cx,cy, got {text!r}") from None
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], np.float64)


def option(text: str) -> tuple[str, object]:
    key, separator, value = text.partition("=")
    if not separator:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def add_matcher_options(parser: argparse.ArgumentParser, multiple: bool) -> None:
    choices = sorted(REGISTRY)
    if multiple:
        parser.add_argument(
            "--matcher",
            action="append",
            choices=choices,
            help=f"matcher to evaluate, repeatable (default {DEFAULT_MATCHER})",
        )
    else:
        parser.add_argument("--matcher", choices=choices, help=f"default {DEFAULT_MATCHER}")
    parser.add_argument("--resize", type=int, help="longest edge the matcher sees (pixels)")
    parser.add_argument("--max-matches", type=int, help="keep the N most confident matches")
    parser.add_argument("--match-threshold", type=float, help="minimum match confidence")
    parser.add_argument(
        "--set",
        type=option,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any other matcher option, e.g. --set ratio=0.9 (see `list`)",
    )
    parser.add_argument(
        "--prealign",
        choices=PREALIGNMENTS,
        help="before matching: the learning-free global alignment over any rotation, with "
        "verification (global, the default), or nothing (none)",
    )


def add_device_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--device",
        choices=DEVICES,
        default="auto",
        help="where networks run: auto (CUDA, then MPS, then CPU; the default), cpu, cuda, mps",
    )


def resolved_device(args) -> str:
    """The device ``--device`` names, resolved; a missing one ends the command with a
    one-line message."""
    try:
        return str(resolve_device(args.device))
    except DeviceError as error:
        raise SystemExit(f"error: {error}") from None


def device_options(matcher: str, device: str) -> dict:
    """``{"device": device}`` for a matcher with a network, else nothing."""
    return {"device": device} if "device" in REGISTRY[matcher].matcher_class().BUILD_KEYS else {}


def add_estimator_options(parser: argparse.ArgumentParser, model_help: str) -> None:
    parser.add_argument("--model", choices=MODELS, help=f"geometric model ({model_help})")
    parser.add_argument(
        "--method", choices=SUPPORTED_METHODS["homography"], help=f"default {ESTIMATOR.method}"
    )
    parser.add_argument(
        "--threshold", type=float, help=f"inlier threshold in px (default {ESTIMATOR.threshold})"
    )
    parser.add_argument("--confidence", type=float, help=f"default {ESTIMATOR.confidence}")
    parser.add_argument("--max-iters", type=int, help=f"default {ESTIMATOR.max_iters}")


def settings_from_args(args, matcher: str | None = None) -> MatchSettings:
    """The settings a command line describes: ``--settings FILE`` (match) when given, each
    option given on the line overriding it, defaults for the rest."""
    base = MatchSettings()
    if getattr(args, "settings", None):
        base = MatchSettings.from_dict(json.loads(Path(args.settings).read_text()))
    options = dict(base.matcher_options) if matcher in (None, base.matcher) else {}
    options.update(dict(args.set))
    for key, value in (
        ("resize_max", args.resize),
        ("max_matches", args.max_matches),
        ("match_threshold", args.match_threshold),
    ):
        if value is not None:
            options[key] = value
    fit = {
        "model": args.model,
        "method": args.method,
        "threshold": args.threshold,
        "confidence": args.confidence,
        "max_iters": args.max_iters,
    }
    given = {key: value for key, value in fit.items() if value is not None}
    K0, K1 = getattr(args, "intrinsics0", None), getattr(args, "intrinsics1", None)
    return MatchSettings(
        matcher or getattr(args, "matcher", None) or base.matcher,
        options,
        EstimatorOptions(**{**vars(base.estimator), **given}),
        args.prealign or base.prealign,
        getattr(args, "nonrigid", False) or base.nonrigid,
        base.K0 if K0 is None else K0,
        base.K1 if K1 is None else K1,
    )


@contextlib.contextmanager
def progress_bar(enabled: bool):
    """A stage progress bar on stderr for long runs (a ``progress(fraction, stage)``
    callable), or None."""
    if not enabled:
        yield None
        return
    from tqdm import tqdm

    with tqdm(total=100, unit="%", file=sys.stderr, leave=False) as bar:

        def progress(fraction: float, stage: str) -> None:
            bar.set_postfix_str(stage, refresh=False)
            bar.update(round(100 * fraction) - bar.n)

        yield progress
