"""``matchanything serve`` as a process: SIGTERM and SIGINT stop it cleanly (exit 0, a
running tracks job cancelled, its viewer ended, an annotation edit in flight committed or
not but every committed one kept, no scratch left); a SIGKILLed server's scratch is swept
by the next start and its landmark database stays sound."""

import os
import signal
import sqlite3
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from gradio_client import Client, handle_file
from helpers import offline_page, write_pair
from test_app_tracks import run_tracks, zip_of
from test_tracks import synthetic_video

from app.lifecycle import OWNER_FILE, SCRATCH_PREFIX
from app.viewers import free_port
from matchers.geometry import warp_points

ROOT = Path(__file__).resolve().parents[1]


class Server:
    """``python -m app.cli serve`` with its own TMPDIR and database under ``folder``."""

    def __init__(self, folder: Path):
        self.tmp = folder / "tmp"
        self.tmp.mkdir(exist_ok=True)
        self.database = folder / "gt.sqlite"
        self.port = free_port()
        env = {**os.environ, "TMPDIR": str(self.tmp), "GRADIO_ANALYTICS_ENABLED": "False"}
        env.pop("GRADIO_TEMP_DIR", None)  # the server's uploads go into its own scratch
        command = [sys.executable, "-m", "app.cli", "serve", "--port", str(self.port)]
        self.log = (folder / f"serve-{self.port}.log").open("w")
        self.process = subprocess.Popen(
            [*command, "--db", str(self.database)],
            cwd=ROOT,
            env=env,
            stdout=self.log,
            stderr=subprocess.STDOUT,
        )
        self.url = f"http://127.0.0.1:{self.port}/"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            assert self.process.poll() is None, self.log_text()
            try:
                urllib.request.urlopen(self.url, timeout=2)
                return
            except OSError:
                time.sleep(0.5)
        self.process.kill()
        pytest.fail(f"the server did not answer: {self.log_text()}")

    def log_text(self) -> str:
        self.log.flush()
        return Path(self.log.name).read_text()

    def scratch(self) -> list[Path]:
        return sorted(self.tmp.glob(f"{SCRATCH_PREFIX}*"))

    def stop(self, number=signal.SIGTERM, timeout=90) -> int:
        self.process.send_signal(number)
        status = self.process.wait(timeout=timeout)
        self.log.close()
        return status


@pytest.fixture
def start_server():
    """``start_server(folder)`` starts a ``Server``; any still running when the test ends
    (it failed or was skipped before stopping it) is killed."""
    started: list[Server] = []

    def start(folder: Path) -> Server:
        started.append(Server(folder))
        return started[-1]

    yield start
    for server in started:
        if server.process.poll() is None:
            server.process.kill()
            server.process.wait()


def children_of(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == pid:
            found.append(int(entry.name))
    return found


def alive(pid: int) -> bool:
    try:
        return (Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]) != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("number", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_stop_signal_exits_0_and_leaves_no_scratch(tmp_path, number, start_server):
    server = start_server(tmp_path)
    (scratch,) = server.scratch()
    assert (scratch / OWNER_FILE).read_text() == str(server.process.pid)
    path0, path1, _ = write_pair(tmp_path)
    client = Client(server.url, verbose=False)
    client.predict(
        image0=handle_file(str(path0)),
        image1=handle_file(str(path1)),
        matcher="sift",
        api_name="/match",
    )
    client.predict(api_name="/export")  # an export and two uploads in the scratch
    assert server.stop(number) == 0, server.log_text()
    assert list(server.tmp.iterdir()) == []


def test_a_killed_servers_scratch_is_swept_at_the_next_start(tmp_path, start_server):
    first = start_server(tmp_path)
    (left,) = first.scratch()
    assert first.stop(signal.SIGKILL) == -signal.SIGKILL
    assert left.is_dir()  # nothing could clean up
    with sqlite3.connect(first.database) as db:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    second = start_server(tmp_path)
    assert not left.exists() and len(second.scratch()) == 1
    assert second.stop() == 0
    assert list(second.tmp.iterdir()) == []


def test_sigterm_cancels_a_running_tracks_job_and_ends_the_viewers(tmp_path, start_server):
    frames = tmp_path / "frames"
    frames.mkdir()
    synthetic_video(frames, count=40)
    server = start_server(tmp_path)
    client = Client(server.url, verbose=False)
    run_tracks(client, zip_of(frames, tmp_path / "short.zip", limit=4), min_covisible=10)
    viewers = children_of(server.process.pid)
    assert viewers and all(alive(pid) for pid in viewers)  # the session's rerun viewer
    long_run = Client(server.url, verbose=False).submit(
        handle_file(str(zip_of(frames, tmp_path / "long.zip"))),
        "eloftr-tiny",
        1,
        8,
        7,
        0,
        2,
        10,
        1,
        api_name="/tracks",
    )
    deadline = time.monotonic() + 60
    while (
        "matched images" not in str(long_run.status().progress_data) and time.monotonic() < deadline
    ):
        time.sleep(0.5)
    assert "matched images" in str(long_run.status().progress_data)  # it is matching now
    started = time.monotonic()
    assert server.stop() == 0, server.log_text()
    assert time.monotonic() - started < 30  # cancelled, not run to its end
    assert not any(alive(pid) for pid in viewers)
    assert list(server.tmp.iterdir()) == []


@pytest.mark.browser
def test_sigterm_during_an_annotation_edit_keeps_every_committed_edit(tmp_path, start_server):
    from test_annotate_browser import click_image, open_new_pair, wait_status

    path0, path1, H = write_pair(tmp_path, 640, 480)
    server = start_server(tmp_path)
    with offline_page(1500, 1700) as (page, outside):
        page.goto(server.url, wait_until="load")
        open_new_pair(page, "Dr. Stop", "shutdown", path0, path1)
        points = np.array([[100.0, 100.0], [500.0, 120.0], [300.0, 380.0], [420.0, 300.0]])
        partners = np.round(warp_points(points, H))
        for number, ((x, y), (u, v)) in enumerate(zip(points, partners, strict=True), start=1):
            click_image(page, "view0", x, y)
            wait_status(page, "click its partner in image 1")
            click_image(page, "view1", u, v)
            if number < len(points):
                wait_status(page, f"Added landmark {number}")  # committed, the page says so
        status = server.stop()  # while the last edit is in flight
    assert status == 0, server.log_text()
    assert list(server.tmp.iterdir()) == [] and outside == []
    with sqlite3.connect(server.database) as db:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        rows = db.execute("SELECT x0, y0 FROM landmarks WHERE deleted = 0").fetchall()
    committed = {tuple(p) for p in points[:3]}
    assert committed <= set(rows) and len(rows) in (3, 4)
