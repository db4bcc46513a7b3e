"""``matchanything tracks``: video pseudo ground truth (coarse-to-fine tracks, distant pairs,
the rerun recording)."""

from __future__ import annotations

import sys
from pathlib import Path

from matchers.registry import DEFAULT_MATCHER, REGISTRY
from pretrain.jobs import TrackJob, run_jobs
from pretrain.tracks import TrackConfig

from ..tracks_rerun import write_recording
from .common import add_device_option, device_options, option, resolved_device

TRACKS = TrackConfig()  # the defaults of the pipeline's settings


def add_parser(commands) -> None:
    tracks = commands.add_parser(
        "tracks", help="video pseudo ground truth: coarse-to-fine tracks, distant pairs, .rrd"
    )
    tracks.add_argument(
        "inputs",
        type=Path,
        nargs="+",
        help="video files, folders of frames or zips of frames (one sequence each)",
    )
    tracks.add_argument(
        "--out", type=Path, required=True, help="output folder (one subfolder per sequence)"
    )
    tracks.add_argument("--matcher", default=DEFAULT_MATCHER, choices=sorted(REGISTRY))
    tracks.add_argument(
        "--set",
        type=option,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="matcher option",
    )
    tracks.add_argument(
        "--interval", type=int, default=TrackJob.interval, help="keep every N-th frame (paper: 4)"
    )
    tracks.add_argument("--max-frames", type=int, help="kept frames at most")
    tracks.add_argument(
        "--next-frames",
        type=int,
        default=TRACKS.next_frames,
        help="K: match with the next K frames",
    )
    tracks.add_argument(
        "--merge-window",
        type=int,
        default=TRACKS.merge_window,
        help="NMS window in pixels (paper 7; 1 = GIM-style)",
    )
    tracks.add_argument("--no-refine", action="store_true", help="skip the sub-pixel refinement")
    tracks.add_argument(
        "--min-gap",
        type=int,
        default=TRACKS.min_frame_gap,
        help="D: frames apart (original numbering)",
    )
    tracks.add_argument(
        "--min-covisible", type=int, default=TRACKS.min_covisible, help="M: co-visible tracks"
    )
    tracks.add_argument(
        "--min-motion", type=float, default=TRACKS.min_motion, help="P: mean motion in pixels"
    )
    add_device_option(tracks)
    tracks.add_argument("--workers", type=int, default=1, help="sequences processed in parallel")
    tracks.add_argument("--no-rrd", action="store_true", help="do not write the rerun recording")
    tracks.add_argument(
        "--ray",
        metavar="ADDRESS",
        help='run the sequences on Ray: "local" starts one here, "auto" joins the '
        "cluster of this machine (paths must be shared)",
    )
    tracks.set_defaults(run=run)


def run(args) -> int:
    device = device_options(args.matcher, resolved_device(args))
    config = TrackConfig(
        next_frames=args.next_frames,
        merge_window=args.merge_window,
        refine=not args.no_refine,
        min_frame_gap=args.min_gap,
        min_covisible=args.min_covisible,
        min_motion=args.min_motion,
    )
    jobs = [
        TrackJob(
            source=path,
            out=args.out / path.stem if len(args.inputs) > 1 else args.out,
            matcher=args.matcher,
            matcher_options={**dict(args.set), **device},
            config=config,
            interval=args.interval,
            max_frames=args.max_frames,
            recorder=None if args.no_rrd else write_recording,
        )
        for path in args.inputs
    ]
    from tqdm import tqdm

    with tqdm(total=100, desc="tracks", unit="%", file=sys.stderr, leave=False) as bar:

        def progress(fraction: float, text: str) -> None:
            bar.set_postfix_str(text, refresh=False)
            bar.update(round(100 * fraction) - bar.n)

        for summary in run_jobs(jobs, args.workers, args.ray, progress):
            bar.reset()
            print(summary)
    return 0
