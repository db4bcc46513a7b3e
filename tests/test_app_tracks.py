"""The Tracks tab: API run on uploaded frames, job control (estimate, Cancel, the queue of
a server allowing one job), and the embedded rerun viewer in Chromium."""

import re
import time
import urllib.request
import zipfile

import gradio as gr
import pytest
from gradio_client import Client, handle_file
from helpers import SCREENSHOTS, offline_page
from test_tracks import synthetic_video

from app.children import Children
from app.lifecycle import Stopping
from app.tracks_tab import add_tracks_tab
from app.viewers import free_port
from pretrain.tracks import window_pairs


def zip_of(folder, target, step=1, limit=None):
    frames = sorted(folder.glob("*.png"))[::step][:limit]
    with zipfile.ZipFile(target, "w") as archive:
        for path in frames:
            archive.write(path, path.name)
    return target


def tracks_options(**settings) -> dict:
    options = dict(
        matcher="sift",
        interval=1,
        next_frames=3,
        merge_window=7,
        max_frames=0,
        min_gap=2,
        min_covisible=30,
        min_motion=10,
    )
    options.update(settings)
    return options


def run_tracks(client, upload, **settings):
    options = tracks_options(**settings)
    return client.predict(handle_file(str(upload)), *options.values(), api_name="/tracks")


def long_run(client, upload):
    """Submit a run of minutes (ELoFTR-tiny, 40 frames, next 8) and wait until it matches."""
    options = tracks_options(matcher="eloftr-tiny", next_frames=8)
    job = client.submit(handle_file(str(upload)), *options.values(), api_name="/tracks")
    wait_until(lambda: "matched images" in str(job.status().progress_data), 120)
    return job


def wait_until(condition, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.2)


@pytest.fixture
def long_clip(tmp_path):
    frames = tmp_path / "frames"
    frames.mkdir()
    synthetic_video(frames, count=40)
    return zip_of(frames, tmp_path / "long.zip")


def test_tracks_tab_builds_tracks_and_serves_the_recording(app_url, tmp_path):
    synthetic_video(tmp_path)
    client = Client(app_url, verbose=False)
    summary, stats, files, frame = run_tracks(client, zip_of(tmp_path, tmp_path / "f.zip"))
    assert "tracks" in summary and stats["tracks"] > 100 and stats["selected_pairs"] >= 1
    assert sorted(p.rsplit("/", 1)[-1] for p in files) == ["pairs.npz", "stats.json", "tracks.rrd"]
    viewer = re.search(r'src="(http://127\.0\.0\.1:\d+/[^"]*)"', frame)[1]
    with urllib.request.urlopen(viewer, timeout=10) as response:
        assert response.status == 200
    link = client.predict(60, api_name="/tracks_view3d")
    port = int(re.search(r"127\.0\.0\.1:(\d+)/", link)[1])
    assert "camera path" in link
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as response:
        assert response.status == 200


def test_the_estimate_matches_the_run_and_no_pair_is_explained(app_url, tmp_path):
    synthetic_video(tmp_path, count=6)
    client = Client(app_url, verbose=False)
    upload = zip_of(tmp_path, tmp_path / "f.zip")
    options = tracks_options(min_covisible=1000)
    estimate = client.predict(
        handle_file(str(upload)), *options.values(), api_name="/tracks_estimate"
    )
    assert "6 of 6 frames kept, 12 frame pairs to match" in estimate
    summary, stats, *_ = run_tracks(client, upload, min_covisible=1000)
    assert stats["matched_pairs"] == 12 and stats["selected_pairs"] == 0
    # 15 candidates: the 9 at most 2 frames apart fail the gap, the other 6 co-visibility.
    rejections = stats["pair_rejections"]
    assert rejections["candidates"] == 15 and rejections["rejected"]["covisible"] == 6
    advised = rejections["advice"]["min_covisible"]
    assert advised <= rejections["closest"]["covisible"]
    assert "No pair selected" in summary and "co-visibility rejected 6" in summary
    assert f"Try co-visible tracks (M) {advised}." in summary
    assert run_tracks(client, upload, min_covisible=advised)[1]["selected_pairs"] >= 1


def matched_pair(text: str) -> int:
    """The index among the run's matched pairs (40 frames, next 8) of the last one named."""
    i, j = map(int, re.findall(r"matched images (\d+) and (\d+)", text)[-1])
    return window_pairs(40, 8).index((i, j))


def test_cancel_stops_a_running_job_at_its_next_pair(app_url, long_clip):
    client = Client(app_url, verbose=False)
    job = long_run(client, long_clip)
    seen = matched_pair(str(job.status().progress_data))
    pressed = time.monotonic()
    client.predict(api_name="/tracks_cancel")
    summary, stats, files, frame = job.result(timeout=120)
    print(f"Cancel to cancelled status: {time.monotonic() - pressed:.1f} s")
    assert summary.startswith("**Cancelled** after") and "nothing was kept" in summary
    # The pair in flight is finished, no other (one more: the status read may lag by one).
    assert matched_pair(summary) - seen <= 2
    assert stats is None and not files and frame == ""


@pytest.fixture
def one_job_app(tmp_path):
    """A server with only the Tracks tab, allowing one tracks job at a time; (url, queue)."""
    children = Children()
    with gr.Blocks() as demo:
        jobs = add_tracks_tab(str(tmp_path), "127.0.0.1", Stopping(), children, max_jobs=1)
    demo.queue()
    demo.launch(server_port=free_port(), prevent_thread_lock=True, quiet=True)
    yield demo.local_url, jobs
    demo.close()
    children.end_all()


def test_a_second_job_waits_with_its_place_shown_and_starts_when_the_first_ends(
    one_job_app, long_clip
):
    url, jobs = one_job_app
    first, second = Client(url, verbose=False), Client(url, verbose=False)
    running = long_run(first, long_clip)
    options = tracks_options(matcher="eloftr-tiny", next_frames=8)
    waiting = second.submit(handle_file(str(long_clip)), *options.values(), api_name="/tracks")
    wait_until(lambda: any("Waiting: 1 job ahead" in o[0] for o in waiting.outputs()), 30)
    third = Client(url, verbose=False)
    last = third.submit(handle_file(str(long_clip)), *options.values(), api_name="/tracks")
    wait_until(lambda: any("Waiting: 2 jobs ahead" in o[0] for o in last.outputs()), 30)
    assert jobs.counts() == (1, 2)
    third.predict(api_name="/tracks_cancel")  # leaves the line
    assert last.result(timeout=30)[0].startswith("**Cancelled** before it started")
    assert jobs.counts() == (1, 1)
    with pytest.raises(Exception, match="already has a tracks job"):  # noqa: B017 - AppError
        run_tracks(first, long_clip)  # one job per session
    first.predict(api_name="/tracks_cancel")
    assert running.result(timeout=30)[0].startswith("**Cancelled**")
    wait_until(lambda: "Running" in waiting.outputs()[-1][0], 30)  # its turn came
    second.predict(api_name="/tracks_cancel")
    assert waiting.result(timeout=30)[0].startswith("**Cancelled** after")
    assert jobs.counts() == (0, 0)


def test_tracks_tab_explains_bad_input(app_url, tmp_path):
    text = tmp_path / "notes.txt"
    text.write_text("not a video")
    with pytest.raises(Exception, match="not a readable video"):
        run_tracks(Client(app_url, verbose=False), text)


@pytest.mark.browser
@pytest.mark.data
def test_kitti_recording_in_the_embedded_viewer(app_url, data_dir, tmp_path):
    upload = zip_of(data_dir / "video/kitti_seq1/image_l", tmp_path / "kitti.zip", step=2, limit=12)
    # Offline, as a user's machine may be; the app's viewer page needs nothing outside.
    with offline_page(1500, 1300) as (page, _):
        page.goto(app_url, wait_until="load")
        page.get_by_role("tab", name="Tracks").click()
        page.locator("#tracks_file input[type=file]").set_input_files(str(upload))
        page.locator("#tracks_file").get_by_text("kitti.zip").first.wait_for()
        for label, value in (
            ("Keep every N-th frame", "1"),
            ("Match with the next K frames", "3"),
            ("Pairs: frames apart, more than", "4"),
            ("Pairs: co-visible tracks", "100"),
        ):
            field = page.get_by_label(label)
            field.fill(value)
        page.locator("#tracks_run").click()
        page.locator("#tracks_viewer iframe").wait_for(timeout=240_000)
        frame = page.frame_locator("#tracks_viewer iframe")
        frame.locator("canvas").first.wait_for(timeout=60_000)
        page.wait_for_timeout(15_000)  # the wasm viewer loads and draws the recording
        # The viewer draws on the CPU (software WebGL): a capture can take a minute.
        page.screenshot(
            path=str(SCREENSHOTS / "tracks_viewer.png"), full_page=True, timeout=120_000
        )
        assert "tracks" in page.locator("#tracks_summary").inner_text()
