"""The Tracks tab: API run on uploaded frames, and the embedded rerun viewer in Chromium."""

import re
import urllib.request
import zipfile

import pytest
from gradio_client import Client, handle_file
from helpers import SCREENSHOTS, offline_page
from test_tracks import synthetic_video


def zip_of(folder, target, step=1, limit=None):
    frames = sorted(folder.glob("*.png"))[::step][:limit]
    with zipfile.ZipFile(target, "w") as archive:
        for path in frames:
            archive.write(path, path.name)
    return target


def run_tracks(client, upload, **settings):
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
    return client.predict(handle_file(str(upload)), *options.values(), api_name="/tracks")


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


def test_tracks_tab_explains_bad_input(app_url, tmp_path):
    text = tmp_path / "notes.txt"
    text.write_text("not a video")
    with pytest.raises(Exception, match="not a readable video"):
        run_tracks(Client(app_url, verbose=False), text)


@pytest.mark.browser
@pytest.mark.data
def test_kitti_recording_in_the_embedded_viewer(app_url, data_dir, tmp_path):
    upload = zip_of(data_dir / "video/kitti_seq1/image_l", tmp_path / "kitti.zip", step=2, limit=12)
    # The rerun viewer page asks for web fonts, telemetry and a version check: aborted, as
    # offline; the recording must render without them.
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
        page.screenshot(path=str(SCREENSHOTS / "tracks_viewer.png"), full_page=True)
        assert "tracks" in page.locator("#tracks_summary").inner_text()
