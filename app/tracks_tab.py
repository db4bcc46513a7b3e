"""The Tracks tab: video pseudo ground truth with its rerun recording in the page.

Jobs go through the server's ``JobQueue`` (one per session, ``max_jobs`` at once, the rest
wait with their place shown); Cancel, or the end of the browser session, stops one."""

from __future__ import annotations

import json
import shutil
import tempfile
import time
import uuid
from pathlib import Path

import gradio as gr
from gradio.context import Context

from matchers.reconstruction import intrinsics_from_fov
from matchers.registry import DEFAULT_MATCHER
from pretrain.job_queue import MAX_RUNNING_JOBS, JobQueue, SessionBusy
from pretrain.jobs import JobCancelled, PairCosts, TrackJob, duration
from pretrain.scene_inputs import sequence_scene
from pretrain.tracks import TrackConfig

from .children import Children
from .lifecycle import ShuttingDown, Stopping
from .tracks_rerun import RECORDING, write_recording
from .ui_common import (
    close_resource,
    error_message,
    fov_slider,
    matcher_choices,
    user_errors,
    viewer_link,
)
from .viewers import RerunWebViewer, SceneViewer

TRACKS = TrackConfig()  # the defaults of the pipeline's settings
MAX_FRAMES = 40  # the tab's default "frames at most": a run of minutes, not hours
WAIT_POLL_S = 0.5  # how often a waiting job refreshes its place in line
NO_UPLOAD = "Upload a video or a zip of frames: the frames and pairs to match, and the time."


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


def tracks_job(
    path,
    matcher,
    interval,
    next_frames,
    merge_window,
    max_frames,
    min_gap,
    min_covisible,
    min_motion,
    out: Path = Path(),
) -> TrackJob:
    """The job the tab's settings describe (empty numbers take the defaults)."""

    def number(value, default):
        return default if value is None else value

    config = TrackConfig(
        next_frames=int(number(next_frames, TRACKS.next_frames)),
        merge_window=int(number(merge_window, TRACKS.merge_window)),
        min_frame_gap=int(number(min_gap, TRACKS.min_frame_gap)),
        min_covisible=int(number(min_covisible, TRACKS.min_covisible)),
        min_motion=float(number(min_motion, TRACKS.min_motion)),
    )
    return TrackJob(
        Path(path),
        out,
        matcher,
        config=config,
        interval=int(number(interval, TrackJob.interval)),
        max_frames=int(number(max_frames, MAX_FRAMES)) or None,
        recorder=write_recording,
    )


def run_status(result, seconds: float, estimate) -> str:
    """The status after a run: what it built, its time against the estimate, and why no
    pair passed when none did."""
    stats = result.stats()
    text = (
        f"**Done** in {duration(seconds)}"
        + (f" (estimated {duration(estimate.seconds)})" if estimate.seconds else "")
        + f": {stats['frames']} frames, {stats['matched_pairs']} matched pairs, "
        f"{stats['tracks']} tracks (mean length {stats['mean_track_length']:.2f}), "
        f"{stats['selected_pairs']} pair{'s' if stats['selected_pairs'] != 1 else ''} selected."
    )
    if not result.pairs:
        text += f"\n\n**No pair selected.** {result.rejections.reason(result.config)}"
    return text


def waiting_status(ahead: int, jobs: JobQueue) -> str:
    running, _ = jobs.counts()
    return (
        f"**Waiting: {ahead} job{'s' if ahead != 1 else ''} ahead** ({running} of "
        f"{jobs.limit} tracks jobs running on this server). It starts on its own; Cancel "
        "leaves the line."
    )


def _session_of(request: gr.Request | None) -> str:
    """The browser session (or API client) of a request; a fresh id when it has none."""
    return (request.session_hash if request else None) or uuid.uuid4().hex


def add_tracks_tab(
    scratch: str,
    host: str,
    stopping: Stopping,
    children: Children,
    max_jobs: int = MAX_RUNNING_JOBS,
) -> JobQueue:
    """Build the tab inside the current Blocks; runs write into folders under ``scratch``
    (a failed or cancelled run's is removed), viewers are served on ``host`` as
    ``children``, at most ``max_jobs`` runs go at once, and a run stops once ``stopping``
    is set (the server is shutting down), its session presses Cancel or its session
    ends. Returns the tab's job queue."""
    jobs = JobQueue(max_jobs, stopping)
    costs = PairCosts()
    keep = (gr.skip(),) * 4  # the outputs after the status, unchanged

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
        request: gr.Request,
        progress=gr.Progress(),
    ):
        settings = (path, matcher_name, interval, next_frames, merge_window, max_frames)
        settings += (min_gap, min_covisible, min_motion)
        try:
            yield from run_tracks(settings, previous, _session_of(request), progress)
        except SessionBusy as error:
            raise gr.Error(str(error)) from error
        except (JobCancelled, ShuttingDown) as error:
            raise gr.Error(
                "The server is stopping: the tracks run was cancelled. Try again once it is back."
            ) from error
        except Exception as error:  # noqa: BLE001 - any failure must leave a message
            raise gr.Error(error_message(error, "on_tracks")) from error

    def run_tracks(settings, previous, session_id, progress):
        """The run's outputs as it waits, runs and ends (a generator). Nothing that the end
        of a run must release is held across a yield after the run: a generator Gradio
        stops resuming (the server stopping) would hold it."""
        if not settings[0]:
            raise gr.Error("Upload a video or a zip of frames first.")
        estimate = tracks_job(*settings).estimate(costs)  # refuses a bad upload before it waits
        with jobs.place(session_id) as ticket:
            while not ticket.wait(WAIT_POLL_S):
                if ticket.is_set():
                    break
                yield waiting_status(ticket.ahead, jobs), *keep
            if ticket.cancelled.is_set():
                outputs = "**Cancelled** before it started; the previous result stays.", *keep
            else:
                if previous is not None:
                    previous.close()
                yield f"**Running:** {estimate.line()}", None, None, "", None
                outputs = take_turn(settings, ticket, estimate, progress)
        yield outputs

    def take_turn(settings, ticket, estimate, progress):
        """The final outputs of a job whose turn came."""
        with stopping.job():  # refused once the server stops; counted while it runs
            session = TracksSession(Path(tempfile.mkdtemp(dir=scratch)))
            job = tracks_job(*settings, out=session.folder)
            stage = ["reading frames"]

            def report(fraction: float, text: str) -> None:
                stage[0] = text
                progress(fraction, desc=text)

            started = time.perf_counter()
            try:
                progress(0.0, desc="Reading frames")
                outputs = run_session(job, session, report, ticket)
            except JobCancelled:
                session.close()
                if not ticket.cancelled.is_set():
                    raise
                seconds = time.perf_counter() - started
                return (
                    f"**Cancelled** after {duration(seconds)} (last step: {stage[0]}); "
                    "nothing was kept. Build tracks to start again.",
                    None,
                    None,
                    "",
                    None,
                )
            except BaseException:
                session.close()
                raise
        seconds = time.perf_counter() - started
        costs.record(job.matcher, seconds, len(session.result.raw))
        return run_status(session.result, seconds, estimate), *outputs

    def run_session(job, session, report, ticket):
        session.result, _ = job.run(report, cancel=ticket)
        report(0.97, "starting the rerun viewer")
        session.viewer = RerunWebViewer(session.folder / RECORDING, children, host=host)
        stats = json.loads((session.folder / "stats.json").read_text())
        files = [str(session.folder / name) for name in (RECORDING, "pairs.npz", "stats.json")]
        frame = (
            f'<iframe src="{session.viewer.url}" style="width:100%;height:720px;border:0" '
            f'title="rerun viewer"></iframe>'
        )
        return stats, files, frame, session

    def on_estimate(*settings):
        if not settings[0]:
            return NO_UPLOAD
        try:
            return f"**Estimate:** {tracks_job(*settings).estimate(costs).line()}"
        except Exception as error:  # noqa: BLE001 - a bad upload is a message here too
            return f"**Estimate:** {error_message(error, 'on_estimate')}"

    def on_cancel(request: gr.Request):
        if jobs.cancel(_session_of(request)):
            gr.Info("Cancelling the tracks job: it stops at its next step.")
        else:
            gr.Info("No tracks job of this session is running or waiting.")

    def on_session_end(request: gr.Request):
        jobs.cancel(_session_of(request))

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
                    matcher_choices(),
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
                max_frames = gr.Number(
                    MAX_FRAMES, precision=0, minimum=0, label="Frames at most (0 = all)"
                )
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
            with gr.Column(scale=3):
                with gr.Row():
                    tracks_button = gr.Button(
                        "Build tracks", variant="primary", elem_id="tracks_run"
                    )
                    cancel_button = gr.Button("Cancel", variant="stop", elem_id="tracks_cancel")
                tracks_estimate = gr.Markdown(NO_UPLOAD, elem_id="tracks_estimate")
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

    settings = [
        tracks_file,
        tracks_matcher,
        interval,
        next_frames,
        merge_window,
        max_frames,
        min_gap,
        min_covisible,
        min_motion,
    ]
    changes = (tracks_file, tracks_matcher, interval, next_frames, max_frames)
    gr.on(
        [component.change for component in changes],
        on_estimate,
        settings,
        tracks_estimate,
        show_progress="hidden",
        api_name="tracks_estimate",
        trigger_mode="always_last",  # a change made while one is computed is estimated after it
    )
    tracks_button.click(
        on_tracks,
        [*settings, tracks_state],
        [tracks_summary, tracks_stats, tracks_files, tracks_viewer, tracks_state],
        api_name="tracks",
        concurrency_limit=None,  # the job queue limits the runs and shows the waiting ones
        show_progress_on=tracks_viewer,
    ).then(on_estimate, settings, tracks_estimate, show_progress="hidden", api_visibility="private")
    cancel_button.click(on_cancel, None, None, api_name="tracks_cancel", concurrency_limit=None)
    Context.root_block.unload(on_session_end)
    tracks_3d_button.click(
        on_tracks_3d, [tracks_state, tracks_fov], tracks_3d_link, api_name="tracks_view3d"
    )
    return jobs
