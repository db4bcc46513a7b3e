"""Cancelling a session's running match: one flag per browser session, polled by the run's
progress reports (a matcher reports as it advances, so a long run stops at its next
report), set by the page's Cancel button and when the session ends."""

from __future__ import annotations

import threading

from matchers.base import Cancelled, Progress


class SessionRuns:
    """The running matches, by session key; thread-safe."""

    def __init__(self):
        self._lock = threading.Lock()
        self._flags: dict[str, threading.Event] = {}

    def start(self, session: str) -> threading.Event:
        """A fresh flag for ``session``'s new run (a session runs one match at a time)."""
        flag = threading.Event()
        with self._lock:
            self._flags[session] = flag
        return flag

    def finish(self, session: str, flag: threading.Event) -> None:
        with self._lock:
            if self._flags.get(session) is flag:
                del self._flags[session]

    def cancel(self, session: str) -> bool:
        """Ask ``session``'s run to stop; False when none is running."""
        with self._lock:
            flag = self._flags.pop(session, None)
        if flag is None:
            return False
        flag.set()
        return True

    def running(self) -> int:
        with self._lock:
            return len(self._flags)


def stoppable(progress: Progress, flag: threading.Event) -> Progress:
    """``progress`` that first raises ``Cancelled`` once ``flag`` is set."""

    def report(fraction: float, stage: str) -> None:
        if flag.is_set():
            raise Cancelled("the match was cancelled")
        progress(fraction, stage)

    return report
