"""The ``matchanything`` command line: match a pair, evaluate matchers, list them."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import threading
from pathlib import Path

import numpy as np

from annotate.project import EXPORT_FORMATS
from annotate.store import DEFAULT_DATABASE
from matchers.geometry import MODELS, SUPPORTED_METHODS, EstimatorOptions
from matchers.imageio import DEFAULT_MAX_PIXELS, ImageLoadError, load_image
from matchers.registry import DEFAULT_MATCHER, REGISTRY, create_matcher, markdown_table
from matchers.weights import WeightsError


def _intrinsics(text: str | None) -> np.ndarray | None:
    if text is None:
        return None
    try:
        fx, fy, cx, cy = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"intrinsics must be fx,fy,cx,cy, got {text!r}") from None
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], np.float64)


def _option(text: str) -> tuple[str, object]:
    key, separator, value = text.partition("=")
    if not separator:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def _add_matcher_options(parser: argparse.ArgumentParser, multiple: bool) -> None:
    choices = sorted(REGISTRY)
    if multiple:
        parser.add_argument(
            "--matcher",
            action="append",
            choices=choices,
            help=f"matcher to evaluate, repeatable (default {DEFAULT_MATCHER})",
        )
    else:
        parser.add_argument("--matcher", default=DEFAULT_MATCHER, choices=choices)
    parser.add_argument("--resize", type=int, help="longest edge the matcher sees (pixels)")
    parser.add_argument("--max-matches", type=int, help="keep the N most confident matches")
    parser.add_argument("--match-threshold", type=float, help="minimum match confidence")
    parser.add_argument(
        "--set",
        type=_option,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any other matcher option, e.g. --set ratio=0.9 (see `list`)",
    )
    parser.add_argument(
        "--rotation-search",
        action="store_true",
        help="also match image 0 turned by 90, 180 and 270 degrees and keep the turn whose "
        "fit has the most inliers (unknown orientation; 4x the matching time)",
    )


def _matcher_overrides(args) -> dict:
    overrides = dict(args.set)
    for key, value in (
        ("resize_max", args.resize),
        ("max_matches", args.max_matches),
        ("match_threshold", args.match_threshold),
    ):
        if value is not None:
            overrides[key] = value
    return overrides


def _add_estimator_options(parser: argparse.ArgumentParser, model_default: str | None) -> None:
    parser.add_argument(
        "--model",
        choices=MODELS,
        default=model_default,
        help="geometric model" + ("" if model_default else " (default: the dataset's)"),
    )
    parser.add_argument(
        "--method",
        default="ransac",
        choices=SUPPORTED_METHODS["homography"],
        help="robust estimator",
    )
    parser.add_argument("--threshold", type=float, default=3.0, help="inlier threshold (px)")
    parser.add_argument("--confidence", type=float, default=0.99999)
    parser.add_argument("--max-iters", type=int, default=2000)


def _estimator(args, model: str) -> EstimatorOptions:
    return EstimatorOptions(model, args.method, args.threshold, args.confidence, args.max_iters)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="matchanything", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)

    match = commands.add_parser(
        "match", help="match two images and write matches, transform, renderings"
    )
    match.add_argument("image0", type=Path, help="source (moving) image")
    match.add_argument("image1", type=Path, help="target (fixed) image")
    _add_matcher_options(match, multiple=False)
    _add_estimator_options(match, model_default="affine")
    match.add_argument(
        "--intrinsics0",
        type=_intrinsics,
        metavar="FX,FY,CX,CY",
        help="camera of image 0 (needed for --model essential)",
    )
    match.add_argument("--intrinsics1", type=_intrinsics, metavar="FX,FY,CX,CY")
    match.add_argument(
        "--max-pixels", type=int, default=DEFAULT_MAX_PIXELS, help="refuse larger images"
    )
    match.add_argument(
        "--out", type=Path, help="output folder (default ./matchanything_output/IMG0__IMG1)"
    )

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
    _add_matcher_options(evaluate, multiple=True)
    _add_estimator_options(evaluate, model_default=None)
    evaluate.add_argument("--pairs", help="1-based pair positions, e.g. 1-10 (default: all)")
    evaluate.add_argument("--seed", type=int, default=0, help="seed of synthetic warps (Harvard)")
    evaluate.add_argument(
        "--out",
        type=Path,
        default=Path("matchanything_eval"),
        help="folder for pairs.csv, summary.csv, success_rate.png",
    )

    serve = commands.add_parser("serve", help="start the browser app on this machine")
    serve.add_argument(
        "--host", default="127.0.0.1", help="interface to bind (default: local only)"
    )
    serve.add_argument("--port", type=int, default=7860)
    serve.add_argument("--auth", metavar="USER:PASSWORD", help="require a login")
    serve.add_argument("--max-upload-mb", type=int, default=200, help="largest accepted upload")
    serve.add_argument("--concurrency", type=int, default=2, help="requests computed at once")
    serve.add_argument(
        "--max-pixels", type=int, default=DEFAULT_MAX_PIXELS, help="refuse larger images"
    )
    serve.add_argument(
        "--db", type=Path, default=DEFAULT_DATABASE, help="where landmarks are kept (SQLite)"
    )

    view3d = commands.add_parser(
        "view3d", help="relative pose and triangulated points of a pair or a sequence, in viser"
    )
    view3d.add_argument(
        "inputs", type=Path, nargs="+", help="two images, or one folder of frames (a sequence)"
    )
    view3d.add_argument("--matcher", default=DEFAULT_MATCHER, choices=sorted(REGISTRY))
    view3d.add_argument(
        "--fov",
        type=float,
        default=None,
        help="assumed horizontal field of view in degrees (default: EXIF, else 60)",
    )
    view3d.add_argument("--intrinsics0", type=_intrinsics, metavar="FX,FY,CX,CY")
    view3d.add_argument("--intrinsics1", type=_intrinsics, metavar="FX,FY,CX,CY")
    view3d.add_argument("--calib", type=Path, help="KITTI calib.txt (P0 gives the intrinsics)")
    view3d.add_argument("--poses", type=Path, help="KITTI poses.txt (camera-to-world per frame)")
    view3d.add_argument("--step", type=int, default=1, help="keep every N-th frame of a sequence")
    view3d.add_argument("--max-frames", type=int, default=20, help="frames used from a sequence")
    view3d.add_argument(
        "--threshold", type=float, default=1.0, help="epipolar inlier threshold (px)"
    )
    view3d.add_argument("--ply", type=Path, help="write the points as PLY")
    view3d.add_argument("--glb", type=Path, help="write points and camera frustums as GLB")
    view3d.add_argument("--host", default="127.0.0.1")
    view3d.add_argument("--port", type=int, default=8080)
    view3d.add_argument("--no-serve", action="store_true", help="write the files and exit")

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
        type=_option,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="matcher option",
    )
    tracks.add_argument("--interval", type=int, default=4, help="keep every N-th frame (paper: 4)")
    tracks.add_argument("--max-frames", type=int, help="kept frames at most")
    tracks.add_argument(
        "--next-frames", type=int, default=10, help="K: match with the next K frames"
    )
    tracks.add_argument(
        "--merge-window", type=int, default=7, help="NMS window in pixels (paper 7; 1 = GIM-style)"
    )
    tracks.add_argument("--no-refine", action="store_true", help="skip the sub-pixel refinement")
    tracks.add_argument(
        "--min-gap", type=int, default=20, help="D: frames apart (original numbering)"
    )
    tracks.add_argument("--min-covisible", type=int, default=300, help="M: co-visible tracks")
    tracks.add_argument("--min-motion", type=float, default=30.0, help="P: mean motion in pixels")
    tracks.add_argument("--workers", type=int, default=1, help="sequences processed in parallel")
    tracks.add_argument("--no-rrd", action="store_true", help="do not write the rerun recording")
    tracks.add_argument(
        "--ray",
        metavar="ADDRESS",
        help='run the sequences on Ray: "local" starts one here, "auto" joins the '
        "cluster of this machine (paths must be shared)",
    )

    convert = commands.add_parser(
        "convert-checkpoint", help="rewrite a checkpoint as safetensors (tensors only)"
    )
    convert.add_argument("source", type=Path)
    convert.add_argument("target", type=Path, help="output .safetensors file")
    convert.add_argument(
        "--trust-pickle",
        action="store_true",
        help="unpickle a source that holds Python objects (only if you trust it)",
    )

    project = commands.add_parser(
        "project", help="annotation projects: import ground truth, export landmarks, list"
    )
    project.add_argument("--db", type=Path, default=DEFAULT_DATABASE, help="annotation database")
    actions = project.add_subparsers(dest="action", required=True)
    actions.add_parser("list", help="projects, pairs and landmark counts")
    samples = actions.add_parser("import-samples", help="BIRL and WxBS of the shared data")
    samples.add_argument("data_dir", type=Path, help="the shared data folder (../shared/data)")
    anhir = actions.add_parser("import-anhir", help="an ANHIR pair table with its landmarks")
    anhir.add_argument("table", type=Path)
    anhir.add_argument("--name", required=True, help="project to import into")
    wxbs = actions.add_parser("import-wxbs", help="WxBS scenes (01.*, 02.*, corrs.txt)")
    wxbs.add_argument("folder", type=Path)
    wxbs.add_argument("--name", required=True, help="project to import into")
    export = actions.add_parser("export", help="write every pair's landmarks")
    export.add_argument("name", help="project")
    export.add_argument("--format", choices=EXPORT_FORMATS, default="anhir")
    export.add_argument("--out", type=Path, required=True, help="output folder")

    trainer = commands.add_parser(
        "train", help="pre-train an ELoFTR on synthetic, depth-warped and video pairs"
    )
    trainer.add_argument("config", type=Path, help="JSON config (see configs/train/)")
    trainer.add_argument("--out", type=Path, required=True, help="run folder")
    trainer.add_argument("--resume", action="store_true", help="continue from the checkpoint")
    trainer.add_argument("--steps", type=int, help="override optim.steps")
    trainer.add_argument("--device", help="override run.device (cpu, cuda, cuda:1)")
    trainer.add_argument("--threads", type=int, default=1, help="CPU threads for torch")

    listing = commands.add_parser("list", help="list the registered matchers and their options")
    listing.add_argument("--markdown", action="store_true", help="print the docs table")
    return parser


def run_match(args) -> int:
    from matchers.export import write_exports
    from matchers.pipeline import match_pair, reliability_warning, summary_line

    image0 = load_image(args.image0, max_pixels=args.max_pixels)
    image1 = load_image(args.image1, max_pixels=args.max_pixels)
    print(
        f"image 0: {image0.name} {image0.width}x{image0.height} ({image0.format}, "
        f"{image0.original.dtype}); image 1: {image1.name} {image1.width}x{image1.height} "
        f"({image1.format}, {image1.original.dtype})"
    )
    matcher = create_matcher(args.matcher, **_matcher_overrides(args))
    info = REGISTRY[args.matcher]
    expected = f" (about {info.cpu_seconds:.0f} s per pair on a CPU)" if info.cpu_seconds else ""
    print(f"matching with {info.display_name}{expected} ...", flush=True)
    with _progress_bar(enabled=info.cpu_seconds is not None) as progress:
        outcome = match_pair(
            image0,
            image1,
            matcher,
            args.matcher,
            _estimator(args, args.model),
            args.intrinsics0,
            args.intrinsics1,
            progress=progress,
            rotation_search=args.rotation_search,
        )
    print(summary_line(outcome))
    warning = reliability_warning(outcome)
    if warning:
        print(f"warning: {warning}")
    out = args.out or Path("matchanything_output") / f"{args.image0.stem}__{args.image1.stem}"
    written = write_exports(outcome, out)
    print(f"wrote {len(written)} files to {out}: {', '.join(p.name for p in written)}")
    return 0


@contextlib.contextmanager
def _progress_bar(enabled: bool):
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


def run_eval(args) -> int:
    from tqdm import tqdm

    from evaluation.datasets import discover, parse_positions
    from evaluation.report import REPORT_FILES, format_table, write_reports
    from evaluation.runner import evaluate, summarize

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
        matcher = create_matcher(name, **_matcher_overrides(args))
        for dataset in datasets:
            options = _estimator(args, args.model or dataset.model)
            with tqdm(
                total=len(dataset.pairs),
                desc=f"{name} on {dataset.name}",
                leave=False,
                file=sys.stderr,
            ) as bar:
                results += evaluate(
                    matcher,
                    name,
                    dataset,
                    options,
                    on_pair=lambda _: bar.update(),
                    rotation_search=args.rotation_search,
                )
    summaries = summarize(results)
    print(format_table(summaries))
    write_reports(results, summaries, args.out)
    print(f"\nwrote {', '.join(REPORT_FILES)} to {args.out}")
    return 0


def run_serve(args) -> int:
    from .server import launch

    launch(
        args.host,
        args.port,
        args.auth,
        args.max_upload_mb,
        args.concurrency,
        args.max_pixels,
        database=args.db,
    )
    return 0


def run_project(args) -> int:
    from annotate import project
    from annotate.store import LandmarkStore

    with LandmarkStore(args.db) as store:
        if args.action == "import-samples":
            counts = project.import_samples(store, args.data_dir)
            print(", ".join(f"{name}: {n} pairs" for name, n in counts.items()))
        elif args.action == "import-anhir":
            print(f"{len(project.import_anhir_table(store, args.name, args.table))} pairs")
        elif args.action == "import-wxbs":
            print(f"{len(project.import_wxbs(store, args.name, args.folder))} pairs")
        elif args.action == "export":
            written = [
                path
                for pair in store.pairs(args.name)
                for path in project.export_pair(store, pair.id, args.out, args.format)
            ]
            print(f"wrote {len(written)} files to {args.out}")
        else:
            for name in store.projects():
                pairs = store.pairs(name)
                print(f"{name}: {len(pairs)} pairs")
                for pair in pairs:
                    print(f"  {pair.name}: {len(store.landmarks(pair.id))} landmarks")
    return 0


def run_list(args) -> int:
    if args.markdown:
        print(markdown_table())
        return 0
    for info in REGISTRY.values():
        print(f"{info.name}: {info.display_name} ({info.kind}) - {info.description}")
        if info.needs_weights:
            missing = info.missing_weights()
            print(f"    weights: {'MISSING - ' + missing if missing else 'found'}")
        print(f"    options: {json.dumps(info.default_conf())}")
    return 0


def run_view3d(args) -> int:
    from matchers.reconstruction import intrinsics_for, two_view_scene
    from matchers.scene_export import write_glb, write_ply
    from pretrain.scene_inputs import (
        frames_in,
        kitti_intrinsics,
        kitti_poses,
        sequence_scene,
    )

    matcher = create_matcher(args.matcher)
    if len(args.inputs) == 1 and args.inputs[0].is_dir():
        from pretrain.tracks import TrackConfig, build_tracks
        from pretrain.video import read_frames

        frames = read_frames(args.inputs[0], args.step, args.max_frames)
        print(f"tracking {len(frames)} frames ...", flush=True)
        result = build_tracks(frames, matcher, TrackConfig(next_frames=3))
        first = load_image(frames_in(args.inputs[0])[0])
        K = kitti_intrinsics(args.calib) if args.calib else intrinsics_for(first, args.fov)
        poses = [kitti_poses(args.poses)[i] for i in frames.indices] if args.poses else None
        scene = sequence_scene(result, K, poses)
    elif len(args.inputs) == 2:
        image0, image1 = (load_image(p) for p in args.inputs)
        K0 = args.intrinsics0 if args.intrinsics0 is not None else intrinsics_for(image0, args.fov)
        K1 = args.intrinsics1 if args.intrinsics1 is not None else intrinsics_for(image1, args.fov)
        result = two_view_scene(
            image0.rgb, image1.rgb, matcher.match(image0.rgb, image1.rgb), K0, K1, args.threshold
        )
        if not result.success:
            print(f"error: no relative pose: {result.reason}", file=sys.stderr)
            return 2
        scene = result.scene
        angle = np.degrees(np.arccos(np.clip((np.trace(result.R) - 1) / 2, -1, 1)))
        print(
            f"{result.num_inliers} inliers; rotation {angle:.2f} deg, "
            f"translation direction {np.round(result.t, 3).tolist()}"
        )
    else:
        raise ValueError("view3d takes two images or one folder of frames")
    print(f"{len(scene.cameras)} cameras, {len(scene.points)} points")
    for path, writer in ((args.ply, write_ply), (args.glb, write_glb)):
        if path:
            writer(scene, path)
            print(f"wrote {path}")
    if not args.no_serve:
        from .viewers import SceneViewer

        viewer = SceneViewer(scene, args.host, args.port)
        print(f"3D view at http://{args.host}:{args.port}  (Ctrl+C to stop)", flush=True)
        try:
            threading.Event().wait()
        except KeyboardInterrupt:
            viewer.close()
    return 0


def run_tracks(args) -> int:
    from pretrain.tracks import TrackConfig

    from .tracks_job import TrackJob, run_jobs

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
            matcher_options=dict(args.set),
            config=config,
            interval=args.interval,
            max_frames=args.max_frames,
            rrd=not args.no_rrd,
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


def run_train(args) -> int:
    import torch
    from tqdm import tqdm

    from pretrain.config import load_config
    from pretrain.train import train

    torch.set_num_threads(args.threads)
    overrides: dict = {}
    if args.steps is not None:
        overrides["optim"] = {"steps": args.steps}
    if args.device:
        overrides["run"] = {"device": args.device}
    config = load_config(args.config, overrides)
    every = config.run.log_every
    with tqdm(total=config.optim.steps, desc="train", file=sys.stderr, leave=False) as bar:

        def progress(step: int, record: dict) -> None:
            bar.n = step
            bar.set_postfix_str(f"loss {record['loss']:.4f}", refresh=True)
            if step % every == 0 or step == config.optim.steps:
                tqdm.write(
                    f"step {step}: loss {record['loss']:.4f} (coarse {record['coarse']:.4f}, "
                    f"fine {record['fine']:.4f}, subpixel {record['subpixel']:.4f}) "
                    f"lr {record['lr']:.2e} {record['seconds']:.2f} s/step",
                    file=sys.stdout,
                )

        last = train(config, args.out, resume=args.resume, progress=progress)
    print(f"done at step {last.get('step', config.optim.steps)}; weights in {args.out}")
    return 0


def run_convert(args) -> int:
    from matchers.weights import convert_checkpoint

    count = convert_checkpoint(args.source, args.target, trust_pickle=args.trust_pickle)
    print(f"wrote {count} tensors to {args.target}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handlers = {
        "match": run_match,
        "eval": run_eval,
        "serve": run_serve,
        "view3d": run_view3d,
        "tracks": run_tracks,
        "list": run_list,
        "train": run_train,
        "convert-checkpoint": run_convert,
        "project": run_project,
    }
    try:
        return handlers[args.command](args)
    except (ImageLoadError, WeightsError, ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
