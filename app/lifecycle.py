"""The server's life: its scratch folder, its stop on SIGTERM or SIGINT, and the sweep of
what a killed server left.

Everything a server writes outside the landmark database goes into one scratch folder,
``matchanything-serve-*`` in the temporary folder, which holds the owner's pid
(``owner.pid``); a server starting removes such folders whose owner is gone. On a stop
signal the server stops taking requests, cancels the running tracks jobs and waits for
them, ends its child processes and removes its scratch folder."""

from __future__ import annotations

import atexit
import contextlib
import os
import shutil
import signal
import tempfile
import threading
import time
from pathlib import Path

from .children import Children

SCRATCH_PREFIX = "matchanything-serve-"
OWNER_FILE = "owner.pid"
UNCLAIMED_GRACE_S = 60  # a folder without a pid yet may be a server starting right now
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)
JOBS_GRACE_S = 30  # how long a stop waits for cancelled jobs to end


class ShuttingDown(RuntimeError):
    """Work refused because the server is stopping."""


class Stopping:
    """Set once the server stops; counts the jobs running, which end early once it is set
    (``is_set`` is what ``TrackJob.run`` polls as its ``cancel``)."""

    def __init__(self):
        self._set = threading.Event()
        self._idle = threading.Condition()
        self._running = 0

    def is_set(self) -> bool:
        return self._set.is_set()

    def set(self) -> None:
        self._set.set()

    @contextlib.contextmanager
    def job(self):
        """Count the enclosed work as running; refuse it once the server is stopping."""
        with self._idle:
            if self.is_set():
                raise ShuttingDown("the server is shutting down; try again once it is back")
            self._running += 1
        try:
            yield
        finally:
            with self._idle:
                self._running -= 1
                self._idle.notify_all()

    def wait_idle(self, timeout: float) -> bool:
        """Wait until no job runs; False if some still do after ``timeout`` s."""
        with self._idle:
            return self._idle.wait_for(lambda: self._running == 0, timeout)


class ServerLife:
    """One server's scratch folder (``folder``), stop flag and child processes."""

    def __init__(self, parent: Path | None = None):
        parent = Path(parent or tempfile.gettempdir())
        self.swept = sweep(parent)
        self.folder = Path(tempfile.mkdtemp(prefix=SCRATCH_PREFIX, dir=parent))
        (self.folder / OWNER_FILE).write_text(str(os.getpid()))
        self.stopping = Stopping()
        self.children = Children()
        self._signalled = threading.Event()
        self._previous: dict = {}  # the signal handlers before ``catch_signals``
        atexit.register(self.remove)

    def catch_signals(self) -> None:
        """From now on SIGTERM and SIGINT ask ``serve`` to stop (main thread only; a signal
        during the start is kept)."""
        self._previous = {number: signal.signal(number, self._on_signal) for number in STOP_SIGNALS}

    def serve(self, demo) -> None:
        """Block until a caught signal (or until the server stops), then ``stop``; a second
        signal has its usual effect again."""
        try:
            while not self._signalled.wait(0.5) and demo.is_running:
                pass
        finally:
            for number, handler in self._previous.items():
                signal.signal(number, handler)
        self.stop(demo)

    def stop(self, demo) -> None:
        """Refuse new work and stop serving, let the cancelled jobs end, end the children,
        remove the scratch folder."""
        self.stopping.set()
        demo.close(verbose=False)
        self.stopping.wait_idle(JOBS_GRACE_S)
        self.children.end_all()
        self.remove()

    def remove(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)
        atexit.unregister(self.remove)

    def _on_signal(self, number, frame) -> None:
        self._signalled.set()


def sweep(parent: Path) -> list[Path]:
    """Remove the scratch folders under ``parent`` whose server is gone; those removed."""
    removed = []
    for folder in parent.glob(f"{SCRATCH_PREFIX}*"):
        if folder.is_dir() and not _owner_alive(folder):
            shutil.rmtree(folder, ignore_errors=True)
            removed.append(folder)
    return removed


def _owner_alive(folder: Path) -> bool:
    try:
        pid = int((folder / OWNER_FILE).read_text())
    except (OSError, ValueError):
        return time.time() - folder.stat().st_mtime < UNCLAIMED_GRACE_S
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    try:  # a zombie (killed, not yet collected by its parent) is gone too
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return True
