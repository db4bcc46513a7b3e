"""``matchanything view3d``: relative pose and triangulated points of a pair or a sequence,
served in viser."""

from __future__ import annotations

import sys
import threading
from pathlib import Path

import numpy as np

from matchers.imageio import load_image
from matchers.registry import DEFAULT_MATCHER, REGISTRY, create_matcher

from .common import intrinsics


def add_parser(commands) -> None:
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
    view3d.add_argument("--intrinsics0", type=intrinsics, metavar="FX,FY,CX,CY")
    view3d.add_argument("--intrinsics1", type=intrinsics, metavar="FX,FY,CX,CY")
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
    view3d.set_defaults(run=run)


def run(args) -> int:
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
        from ..viewers import SceneViewer

        viewer = SceneViewer(scene, args.host, args.port)
        print(f"3D view at http://{args.host}:{args.port}  (Ctrl+C to stop)", flush=True)
        try:
            threading.Event().wait()
        except KeyboardInterrupt:
            viewer.close()
    return 0
