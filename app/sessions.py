"""What a closed browser session leaves behind is released soon after it closes.

Gradio keeps a closed session's state for an hour, in case its page comes back. Here it goes
after ``GRACE_S`` (a page back within that time keeps its results): the session's states are
deleted, with their delete callbacks (export folders, viewers), and the memory freed is
handed back to the system (glibc keeps freed heap pages otherwise).
"""

from __future__ import annotations

import datetime
import logging
import threading

import gradio as gr

from .memory import give_back_memory

GRACE_S = 30.0  # seconds a closed session's results are kept for its page to come back
UNLOAD_SLACK_S = 5.0  # uses of a session this soon after its close are its unload handlers'

log = logging.getLogger(__name__)


class SessionReaper:
    """``closed`` is the Blocks' unload handler; ``release`` frees one session now."""

    def __init__(self, demo, grace_s: float = GRACE_S):
        self.demo, self.grace_s = demo, grace_s
        self._timers: dict[str, threading.Timer] = {}
        self._lock = threading.Lock()

    def closed(self, request: gr.Request) -> None:
        session = getattr(request, "session_hash", None)
        if not session:
            return
        # The page's other unload handlers touch the session too, just after this one.
        closed_at = datetime.datetime.now() + datetime.timedelta(seconds=UNLOAD_SLACK_S)
        timer = threading.Timer(self.grace_s, self.release, args=(session, closed_at))
        timer.daemon = True
        with self._lock:
            previous = self._timers.pop(session, None)
            self._timers[session] = timer
        if previous:
            previous.cancel()
        timer.start()

    def release(self, session: str, closed_at: datetime.datetime | None = None) -> None:
        """Delete ``session``'s states, unless its page made a request after ``closed_at``."""
        with self._lock:
            self._timers.pop(session, None)
        holder = getattr(self.demo, "state_holder", None)
        if holder is None or session not in holder:
            return
        used = holder.time_last_used.get(session)
        if closed_at is not None and used is not None and used > closed_at:
            return  # the page came back
        try:
            holder.delete_state(session)
            holder.session_data.pop(session, None)
            holder.time_last_used.pop(session, None)
        except Exception:  # noqa: BLE001 - a failed release must not take the server down
            log.exception("releasing session %s failed", session)
        give_back_memory()
