"""The Tracks tab: video pseudo ground truth with its rerun recording in the page."""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import gradio as gr

from matchers.reconstruction import intrinsics_from_fov
from matchers.registry import DEFAULT_MATCHER, REGISTRY
from pretrain.jobs import JobCancelled, TrackJob
from pretrain.scene_inputs import sequence_scene
from pretrain.tracks import TrackConfig

from .children import Children
from .lifecycle import ShuttingDown, Stopping
from .tracks_rerun import RECORDING, write_recording
from .ui_common import close_resource, fov_slider, matcher_label, user_errors, viewer_link
from .viewers import RerunWebViewer, SceneViewer

TRACKS = TrackConfig()  # the defaults of the pipeline's settings


class TracksSession:
    """One user's tracks run: its output folder and the rerun viewer showing it."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.result = None
        self.viewer: RerunWebViewer | None = None
        self.scene_viewer: SceneViewer | None = None

    def close(self) -> None:
        for viewer in (self.viewer, self.scene_viewer):
            if viewer is not None:
                viewer.close()
        shutil.rmtree(self.folder, ignore_errors=True)


def add_tracks_tab(
    scratch: str,
    host: str,
    stopping: Stopping,
    children: Children,
) -> None:
    """Build the tab inside the current Blocks; runs write into folders under ``scratch``
    (a failed run's is removed), viewers are served on ``host`` as ``children``, and a run
    stops once ``stopping`` is set (the server is shutting down)."""

    @user_errors
    def on_tracks(
        path,
        matcher_name,
        interval,
        next_frames,
        merge_window,
        max_frames,
        min_gap,
        min_covisible,
        min_motion,
        previous,
        progress=gr.Progress(),
    ):
        if not path:
            raise gr.Error("Upload a video or a zip of frames first.")
        if previous is not None:
            previous.close()
        session = TracksSession(Path(tempfile.mkdtemp(dir=scratch)))
        config = TrackConfig(
            next_frames=int(next_frames),
            merge_window=int(merge_window),
            min_frame_gap=int(min_gap),
            min_covisible=int(min_covisible),
            min_motion=float(min_motion),
        )
        job = TrackJob(
            Path(path),
            session.folder,
            matcher_name,
            config=config,
            interval=int(interval),
            max_frames=int(max_frames) or None,
            recorder=write_recording,
        )
        try:
            with stopping.job():
                return run_session(job, session, progress)
        except (JobCancelled, ShuttingDown) as error:
            session.close()
            raise gr.Error(
                "The server is stopping: the tracks run was cancelled. Try again once it is back."
            ) from error
        except BaseException:
            session.close()
            raise

    def run_session(job, session, progress):
        progress(0.0, desc="Reading frames")
        session.result, summary = job.run(
            lambda fraction, text: progress(fraction, desc=text), cancel=stopping
        )
        progress(0.97, desc="Starting the rerun viewer")
        session.viewer = RerunWebViewer(session.folder / RECORDING, children, host=host)
        stats = json.loads((session.folder / "stats.json").read_text())
        files = [str(session.folder / name) for name in (RECORDING, "pairs.npz", "stats.json")]
        frame = (
            f'<iframe src="{session.viewer.url}" style="width:100%;height:720px;border:0" '
            f'title="rerun viewer"></iframe>'
        )
        return summary.split(" -> ")[0], stats, files, frame, session

    @user_errors
    def on_tracks_3d(session, fov_deg):
        if session is None or session.result is None:
            raise gr.Error("Build tracks first; the 3D view chains their frame-to-frame poses.")
        height, width = session.result.frames.images[0].shape[:2]
        scene = sequence_scene(session.result, intrinsics_from_fov(width, height, fov_deg))
        if session.scene_viewer is not None:
            session.scene_viewer.close()
        session.scene_viewer = SceneViewer(scene, host=host)
        detail = (
            f"camera path from chained poses (unit steps), {len(scene.points)} triangulated tracks"
        )
        return viewer_link(host, session.scene_viewer.port, detail)

    tracks_state = gr.State(None, time_to_live=3600, delete_callback=close_resource)
    with gr.Tab("Tracks"):
        gr.Markdown(
            "Video pseudo ground truth: every frame is matched with its next frames, the "
            "matches are merged into tracks, refined, and distant pairs are selected and "
            "verified. Each stage is recorded for the rerun viewer below."
        )
        with gr.Row():
            with gr.Column(scale=1):
                tracks_file = gr.File(label="Video, or zip of frames", elem_id="tracks_file")
                tracks_matcher = gr.Dropdown(
                    [(matcher_label(info), name) for name, info in REGISTRY.items()],
                    value=DEFAULT_MATCHER,
                    label="Matcher",
                )
                interval = gr.Number(
                    TrackJob.interval, precision=0, minimum=1, label="Keep every N-th frame"
                )
                next_frames = gr.Number(
                    TRACKS.next_frames, precision=0, minimum=1, label="Match with the next K frames"
                )
                merge_window = gr.Radio(
                    [("7x7 NMS (paper)", 7), ("within 1 px (GIM)", 1)],
                    value=TRACKS.merge_window,
                    label="Merge",
                )
                max_frames = gr.Number(40, precision=0, minimum=0, label="Frames at most (0 = all)")
                min_gap = gr.Number(
                    TRACKS.min_frame_gap,
                    precision=0,
                    minimum=0,
                    label="Pairs: frames apart, more than",
                )
                min_covisible = gr.Number(
                    TRACKS.min_covisible, precision=0, minimum=1, label="Pairs: co-visible tracks"
                )
                min_motion = gr.Number(
                    TRACKS.min_motion, minimum=0, label="Pairs: mean motion (px)"
                )
                tracks_button = gr.Button("Build tracks", variant="primary", elem_id="tracks_run")
            with gr.Column(scale=3):
                tracks_summary = gr.Markdown(elem_id="tracks_summary")
                tracks_viewer = gr.HTML(elem_id="tracks_viewer")
                with gr.Accordion("Statistics", open=False):
                    tracks_stats = gr.JSON(label="stats.json")
                with gr.Row():
                    tracks_fov = fov_slider("Field of view (deg, horizontal)")
                    tracks_3d_button = gr.Button("Open 3D view", elem_id="tracks_3d")
                tracks_3d_link = gr.Markdown(elem_id="tracks_3d_link")
                tracks_files = gr.File(
                    label="Downloads",
                    file_count="multiple",
                    interactive=False,
                    elem_id="tracks_files",
                )

    tracks_button.click(
        on_tracks,
        [
            tracks_file,
            tracks_matcher,
            interval,
            next_frames,
            merge_window,
            max_frames,
            min_gap,
            min_covisible,
            min_motion,
            tracks_state,
        ],
        [tracks_summary, tracks_stats, tracks_files, tracks_viewer, tracks_state],
        api_name="tracks",
    )
    tracks_3d_button.click(
        on_tracks_3d, [tracks_state, tracks_fov], tracks_3d_link, api_name="tracks_view3d"
    )
