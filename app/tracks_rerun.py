"""A rerun recording of every stage of the video pseudo ground-truth pipeline.

Entities (timeline "frame" = kept-frame index, "pair" = matched or selected pair):
  frames/image                 each kept frame (JPEG)
  frames/image/raw             raw matched points of the frame, from all its pairs
  frames/image/merged          the points kept by the non-maximum merge
  frames/image/tracks          track points, coloured and labelled by track id
  frames/image/trails          each live track's last observations up to this frame
  frames/image/refinement      refinement moves (x10 so they can be seen)
  raw_pairs/canvas, .../lines  every matched frame pair side by side with its matches
  selected/canvas, .../lines   every selected, verified pair with its pseudo-GT matches
  stats/*                      scalars per frame and a text summary
"""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import cv2
import numpy as np

from matchers.render import side_by_side
from pretrain.tracks import TrackResult

OFFSET_GAIN = 10.0  # refinement offsets are sub-pixel; drawn magnified
TRAIL_LENGTH = 5  # a track's trail shows its last observations up to the current frame


def track_colors(track_ids) -> np.ndarray:
    """(N, 3) uint8: a stable colour per track id (golden-ratio walk over hues)."""
    hue = (np.asarray(track_ids, np.float64) * 0.618033988749895) % 1.0
    indices = np.round(hue * 179).astype(np.uint8).reshape(-1, 1, 1)
    hsv = np.concatenate([indices, np.full_like(indices, 220), np.full_like(indices, 255)], axis=2)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB).reshape(-1, 3)


def _pair_canvas(image0: np.ndarray, image1: np.ndarray, kpts0, kpts1):
    """The two frames side by side at full height, and each match as a line on it."""
    canvas, place0, place1 = side_by_side(image0, image1, max_height=max(len(image0), len(image1)))
    return canvas, np.stack([place0(kpts0), place1(kpts1)], axis=1)


RECORDING = "tracks.rrd"  # the recording's file name in a run's folder


def write_recording(result: TrackResult, folder: Path, max_pairs: int = 200) -> Path:
    """Log ``result`` to ``folder``/``RECORDING`` (at most ``max_pairs`` raw pairs); a
    ``TrackJob.recorder``."""
    path = folder / RECORDING
    import rerun as rr
    import rerun.blueprint as rrb

    layout = rrb.Blueprint(
        rrb.Vertical(
            rrb.Spatial2DView(origin="frames/image", name="frame: raw, merged, tracks, refinement"),
            rrb.Horizontal(
                rrb.Spatial2DView(origin="raw_pairs/canvas", name="matched pair"),
                rrb.Spatial2DView(origin="selected/canvas", name="selected pair"),
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(origin="stats", name="stats"),
                rrb.TextDocumentView(origin="stats/summary", name="summary"),
            ),
            row_shares=[3, 2, 2],
        ),
        collapse_panels=True,
    )
    recording = rr.RecordingStream("matchanything_tracks", recording_id=str(uuid.uuid4()))
    recording.save(str(path), default_blueprint=layout)
    frames, tracks = result.frames, result.tracks
    observations_before = tracks.points - tracks.offsets
    # Observations are sorted by track, then frame: track i owns rows starts[i]:ends[i].
    starts = np.searchsorted(tracks.track_ids, np.arange(tracks.count), side="left")
    ends = np.searchsorted(tracks.track_ids, np.arange(tracks.count), side="right")
    for f in range(len(frames)):
        recording.set_time("frame", sequence=f)
        recording.log("frames/image", rr.Image(frames.images[f]).compress(jpeg_quality=80))
        merged = result.merged[f]
        raw_points = [m.kpts0 for (a, _), m in result.raw.items() if a == f]
        raw_points += [m.kpts1 for (_, b), m in result.raw.items() if b == f]
        if raw_points:
            recording.log(
                "frames/image/raw",
                rr.Points2D(np.vstack(raw_points), radii=0.8, colors=[150, 150, 150]),
            )
        recording.log(
            "frames/image/merged", rr.Points2D(merged.points, radii=1.5, colors=[255, 200, 0])
        )
        mask = tracks.frames == f
        ids = tracks.track_ids[mask]
        recording.log(
            "frames/image/tracks",
            rr.Points2D(
                tracks.points[mask],
                radii=2.5,
                colors=track_colors(ids),
                labels=[str(i) for i in ids],
                show_labels=False,
            ),
        )
        trails = [
            (i, tracks.points[starts[i] : ends[i]][tracks.frames[starts[i] : ends[i]] <= f])
            for i in ids
        ]
        trails = [(i, t) for i, t in trails if len(t) > 1]
        if trails:
            recording.log(
                "frames/image/trails",
                rr.LineStrips2D(
                    [t for _, t in trails], colors=track_colors([i for i, _ in trails])
                ),
            )
        moved = mask & (np.abs(tracks.offsets).sum(axis=1) > 0)
        recording.log(
            "frames/image/refinement",
            rr.Arrows2D(
                origins=observations_before[moved],
                vectors=tracks.offsets[moved] * OFFSET_GAIN,
                colors=[255, 60, 200],
            ),
        )
        recording.log("stats/tracks_in_frame", rr.Scalars(float(mask.sum())))
        recording.log("stats/merged_points", rr.Scalars(float(len(merged.points))))
        recording.log("stats/refined_points", rr.Scalars(float(moved.sum())))
    for index, ((a, b), matches) in enumerate(list(result.raw.items())[:max_pairs]):
        recording.set_time("pair", sequence=index)
        canvas, lines = _pair_canvas(
            frames.images[a], frames.images[b], matches.kpts0, matches.kpts1
        )
        recording.log("raw_pairs/canvas", rr.Image(canvas).compress(jpeg_quality=70))
        recording.log(
            "raw_pairs/canvas/lines", rr.LineStrips2D(lines, radii=0.5, colors=[0, 200, 255])
        )
        recording.log("stats/raw_matches", rr.Scalars(float(len(matches))))
    for index, pair in enumerate(result.pairs):
        recording.set_time("pair", sequence=index)
        canvas, lines = _pair_canvas(
            frames.images[pair.frame0], frames.images[pair.frame1], pair.kpts0, pair.kpts1
        )
        recording.log("selected/canvas", rr.Image(canvas).compress(jpeg_quality=70))
        recording.log(
            "selected/canvas/lines",
            rr.LineStrips2D(lines, radii=0.6, colors=track_colors(pair.track_ids)),
        )
        recording.log("stats/selected_pair_matches", rr.Scalars(float(len(pair.kpts0))))
    recording.log(
        "stats/summary",
        rr.TextDocument(json.dumps(result.stats(), indent=2), media_type="text/plain"),
        static=True,
    )
    recording.disconnect()
    return path
