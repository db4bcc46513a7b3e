"""``matchanything match``: register two images, write matches, transform, settings and
renderings."""

from __future__ import annotations

from pathlib import Path

from matchers.imageio import DEFAULT_MAX_PIXELS, load_image
from matchers.registry import REGISTRY, create_matcher

from .common import (
    ESTIMATOR,
    add_device_option,
    add_estimator_options,
    add_matcher_options,
    device_options,
    intrinsics,
    progress_bar,
    resolved_device,
    settings_from_args,
)


def add_parser(commands) -> None:
    match = commands.add_parser(
        "match", help="match two images and write matches, transform, renderings"
    )
    match.add_argument("image0", type=Path, help="source (moving) image")
    match.add_argument("image1", type=Path, help="target (fixed) image")
    match.add_argument(
        "--settings",
        type=Path,
        help="settings.json of an export: replay its settings (options given here win)",
    )
    add_matcher_options(match, multiple=False)
    add_device_option(match)
    add_estimator_options(match, f"default {ESTIMATOR.model}")
    match.add_argument(
        "--nonrigid", action="store_true", help="B-spline deformation on top of the affine"
    )
    match.add_argument(
        "--intrinsics0",
        type=intrinsics,
        metavar="FX,FY,CX,CY",
        help="camera of image 0 (needed for --model essential)",
    )
    match.add_argument("--intrinsics1", type=intrinsics, metavar="FX,FY,CX,CY")
    match.add_argument(
        "--max-pixels", type=int, default=DEFAULT_MAX_PIXELS, help="refuse larger images"
    )
    match.add_argument(
        "--out", type=Path, help="output folder (default ./matchanything_output/IMG0__IMG1)"
    )
    match.set_defaults(run=run)


def run(args) -> int:
    from matchers.export import write_exports
    from matchers.pipeline import match_pair, reliability_warning, summary_line

    settings = settings_from_args(args)
    device = resolved_device(args)
    image0 = load_image(args.image0, max_pixels=args.max_pixels)
    image1 = load_image(args.image1, max_pixels=args.max_pixels)
    print(
        f"image 0: {image0.name} {image0.width}x{image0.height} ({image0.format}, "
        f"{image0.original.dtype}); image 1: {image1.name} {image1.width}x{image1.height} "
        f"({image1.format}, {image1.original.dtype})"
    )
    matcher = create_matcher(
        settings.matcher, **settings.matcher_options, **device_options(settings.matcher, device)
    )
    info = REGISTRY[settings.matcher]
    expected = f" (about {info.cpu_seconds:.0f} s per pair on a CPU)" if info.cpu_seconds else ""
    print(f"matching with {info.display_name}{expected} ...", flush=True)
    with progress_bar(enabled=info.cpu_seconds is not None) as progress:
        outcome = match_pair(image0, image1, matcher, settings, progress=progress)
    print(summary_line(outcome))
    warning = reliability_warning(outcome)
    if warning:
        print(f"warning: {warning}")
    out = args.out or Path("matchanything_output") / f"{args.image0.stem}__{args.image1.stem}"
    written = write_exports(outcome, out)
    print(f"wrote {len(written)} files to {out}: {', '.join(p.name for p in written)}")
    return 0
