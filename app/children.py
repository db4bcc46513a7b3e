"""The app's child processes (the rerun web viewers): started from one thread that lives
as long as the app, reaped as they end, ended together at shutdown.

Linux sends a child's parent-death signal when the *thread* that started it ends, not the
process; the request threads that ask for a viewer come and go (the server prunes idle
ones), so a viewer started from one would die with it and linger as a zombie."""

from __future__ import annotations

import ctypes
import queue
import signal
import subprocess
import threading
from concurrent.futures import Future

REAP_INTERVAL_S = 0.5  # how often ended children are collected


class Children:
    """Start processes with ``start``; ``end_all`` terminates the live ones."""

    def __init__(self):
        self._requests: queue.Queue = queue.Queue()
        self._live: set[subprocess.Popen] = set()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._closed = False

    def start(self, command: list[str], **options) -> subprocess.Popen:
        """``subprocess.Popen(command, **options)``, run from the long-lived thread; the
        child gets SIGTERM if this process dies. Refused after ``end_all``."""
        with self._lock:
            if self._closed:
                raise RuntimeError("the app is stopping; no new viewer is started")
            if self._thread is None:
                self._thread = threading.Thread(target=self._serve, name="children", daemon=True)
                self._thread.start()
        started: Future = Future()
        self._requests.put((command, options, started))
        return started.result()

    def live(self) -> list[subprocess.Popen]:
        with self._lock:
            return [p for p in self._live if p.poll() is None]

    def end_all(self, timeout: float = 10.0) -> None:
        """Start no more; terminate every live child, kill those still running after
        ``timeout`` s."""
        with self._lock:
            self._closed = True
        running = self.live()
        for process in running:
            process.terminate()
        for process in running:
            try:
                process.wait(timeout)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()

    def _serve(self) -> None:
        while True:
            try:
                command, options, started = self._requests.get(timeout=REAP_INTERVAL_S)
            except queue.Empty:
                self._reap()
                continue
            try:
                process = subprocess.Popen(command, preexec_fn=die_with_parent, **options)
            except Exception as error:  # noqa: BLE001 - handed to the caller
                started.set_exception(error)
                continue
            with self._lock:
                self._live.add(process)
            started.set_result(process)

    def _reap(self) -> None:
        with self._lock:
            self._live = {p for p in self._live if p.poll() is None}


def die_with_parent() -> None:
    """In the child before exec: get SIGTERM when the thread that started it ends (Linux
    prctl; the ``Children`` thread lives as long as the process)."""
    PR_SET_PDEATHSIG = 1
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass
