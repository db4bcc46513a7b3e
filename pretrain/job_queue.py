"""A server's tracks jobs: at most ``limit`` run at once and one per session; the others
wait their turn in arrival order.

Each job holds a ``Ticket`` from ``JobQueue.join``: its place in line, and its cancel
flag, which ``TrackJob.run`` polls (``is_set``). ``cancel(session)`` sets it, for the
session's Cancel button and for the end of the session."""

from __future__ import annotations

import contextlib
import threading

MAX_RUNNING_JOBS = 2  # tracks jobs a server runs at once


class SessionBusy(RuntimeError):
    """The session already has a tracks job running or waiting."""


class Ticket:
    """One job's place: waiting, then running, until it leaves the queue."""

    def __init__(self, queue: JobQueue, session: str):
        self.queue, self.session = queue, session
        self.cancelled = threading.Event()  # set by ``JobQueue.cancel``

    def is_set(self) -> bool:
        """Whether the job should stop: cancelled, or the queue's ``stopping`` is set."""
        stopping = self.queue.stopping
        return self.cancelled.is_set() or (stopping is not None and stopping.is_set())

    def wait(self, timeout: float) -> bool:
        """True once this job may run; False after ``timeout`` s of waiting, or at once
        when it is cancelled."""
        return self.queue._wait(self, timeout)

    @property
    def ahead(self) -> int:
        """Jobs that must end before this one starts (0 once it runs)."""
        return self.queue._ahead(self)


class JobQueue:
    """At most ``limit`` running tickets, one ticket per session; ``stopping`` (anything
    with ``is_set()``, e.g. the server's stop flag) cancels every ticket once set."""

    def __init__(self, limit: int = MAX_RUNNING_JOBS, stopping=None):
        if limit < 1:
            raise ValueError(f"at least one tracks job must be allowed to run (got {limit})")
        self.limit, self.stopping = limit, stopping
        self._changed = threading.Condition()
        self._waiting: list[Ticket] = []
        self._running: list[Ticket] = []

    def join(self, session: str) -> Ticket:
        """A ticket for ``session``, running at once when a slot is free.

        Raises:
            SessionBusy: the session already holds a ticket.
        """
        with self._changed:
            if any(t.session == session for t in self._waiting + self._running):
                raise SessionBusy(
                    "This session already has a tracks job running or waiting: cancel it, "
                    "or wait for it to end."
                )
            ticket = Ticket(self, session)
            self._waiting.append(ticket)
            self._admit()
            return ticket

    def leave(self, ticket: Ticket) -> None:
        """The job ended (or never started): its slot goes to the next in line."""
        with self._changed:
            for line in (self._waiting, self._running):
                if ticket in line:
                    line.remove(ticket)
            self._admit()

    @contextlib.contextmanager
    def place(self, session: str):
        """``join``, and ``leave`` however the enclosed work ends."""
        ticket = self.join(session)
        try:
            yield ticket
        finally:
            self.leave(ticket)

    def cancel(self, session: str) -> bool:
        """Cancel the session's job: a waiting one leaves the line, a running one stops at
        its next check. False when the session has none."""
        with self._changed:
            tickets = [t for t in self._waiting + self._running if t.session == session]
            for ticket in tickets:
                ticket.cancelled.set()
                if ticket in self._waiting:
                    self._waiting.remove(ticket)
            self._admit()
            return bool(tickets)

    def counts(self) -> tuple[int, int]:
        """(running, waiting) jobs."""
        with self._changed:
            return len(self._running), len(self._waiting)

    def _admit(self) -> None:
        while self._waiting and len(self._running) < self.limit:
            self._running.append(self._waiting.pop(0))
        self._changed.notify_all()

    def _wait(self, ticket: Ticket, timeout: float) -> bool:
        with self._changed:
            self._changed.wait_for(lambda: ticket in self._running or ticket.is_set(), timeout)
            return ticket in self._running and not ticket.is_set()

    def _ahead(self, ticket: Ticket) -> int:
        with self._changed:
            return self._waiting.index(ticket) + 1 if ticket in self._waiting else 0
