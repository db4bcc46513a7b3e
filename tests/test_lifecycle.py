"""The server's life in pieces: sweeping a killed server's scratch, the stop flag that
cancels jobs, and child processes that outlive their request thread and are reaped."""

import os
import subprocess
import threading
import time
from pathlib import Path

import pytest

from app.children import Children
from app.lifecycle import OWNER_FILE, SCRATCH_PREFIX, ServerLife, ShuttingDown, Stopping, sweep
from pretrain.jobs import JobCancelled, TrackJob


def dead_pid() -> int:
    process = subprocess.Popen(["true"])
    process.wait()
    return process.pid


def scratch(parent: Path, name: str, pid: int | None, age_s: float = 0) -> Path:
    folder = parent / f"{SCRATCH_PREFIX}{name}"
    folder.mkdir()
    (folder / "export.zip").write_text("left over")
    if pid is not None:
        (folder / OWNER_FILE).write_text(str(pid))
    then = time.time() - age_s
    os.utime(folder, (then, then))
    return folder


def test_sweep_removes_only_folders_whose_server_is_gone(tmp_path):
    dead = scratch(tmp_path, "dead", dead_pid())
    live = scratch(tmp_path, "live", os.getpid())
    starting = scratch(tmp_path, "starting", None)  # no pid yet: maybe a server starting
    abandoned = scratch(tmp_path, "abandoned", None, age_s=3600)
    other = tmp_path / "someone-else"
    other.mkdir()
    assert sorted(sweep(tmp_path)) == sorted([dead, abandoned])
    assert live.is_dir() and starting.is_dir() and other.is_dir()
    assert not dead.exists() and not abandoned.exists()


def test_a_server_life_marks_its_folder_and_removes_it(tmp_path):
    leftover = scratch(tmp_path, "old", dead_pid())
    life = ServerLife(tmp_path)
    assert life.swept == [leftover] and not leftover.exists()
    assert (life.folder / OWNER_FILE).read_text() == str(os.getpid())
    assert life.folder.name.startswith(SCRATCH_PREFIX)
    life.remove()
    assert not life.folder.exists()


def test_stopping_refuses_new_jobs_and_waits_for_running_ones():
    stopping = Stopping()
    entered, release = threading.Event(), threading.Event()

    def work():
        with stopping.job():
            entered.set()
            release.wait(10)

    worker = threading.Thread(target=work)
    worker.start()
    entered.wait(10)
    stopping.set()
    with pytest.raises(ShuttingDown):
        with stopping.job():
            pass
    assert not stopping.wait_idle(0.2)  # one job still runs
    release.set()
    assert stopping.wait_idle(10)
    worker.join()


def test_a_cancelled_tracks_job_stops_before_matching(tmp_path):
    from test_tracks import synthetic_video

    synthetic_video(tmp_path)
    stopping = Stopping()
    stopping.set()
    job = TrackJob(tmp_path, tmp_path / "out", "sift", interval=1)
    with pytest.raises(JobCancelled, match="cancelled"):
        job.run(cancel=stopping)
    assert not (tmp_path / "out").exists()


def state(pid: int) -> str | None:
    """The process state letter ('S', 'Z', ...), None when there is no such process."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return None


def wait_for(condition, timeout=10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.1)
    return False


def test_children_outlive_their_request_thread_are_reaped_and_ended():
    children = Children()
    started = {}
    request = threading.Thread(target=lambda: started.update(p=children.start(["sleep", "60"])))
    request.start()
    request.join()  # Linux's parent-death signal would fire here for a child of this thread
    first = started["p"]
    time.sleep(0.5)
    assert first.poll() is None and state(first.pid) == "S"
    os.kill(first.pid, 9)  # it ends by itself: reaped, not left a zombie
    assert wait_for(lambda: state(first.pid) is None)
    second = children.start(["sleep", "60"])
    children.end_all()
    assert second.poll() is not None and state(second.pid) is None
    with pytest.raises(RuntimeError, match="stopping"):
        children.start(["sleep", "1"])
