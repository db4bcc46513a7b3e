"""A process's resident memory and open file descriptors, sampled in the background
(psutil when installed, else Linux's /proc)."""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field


def rss_and_fds(pid: int) -> tuple[int, int]:
    """(resident bytes, open file descriptors) of ``pid``."""
    try:
        import psutil
    except ImportError:
        with open(f"/proc/{pid}/status") as status:
            kib = next(int(line.split()[1]) for line in status if line.startswith("VmRSS:"))
        return kib * 1024, len(os.listdir(f"/proc/{pid}/fd"))
    process = psutil.Process(pid)
    return process.memory_info().rss, process.num_fds()


@dataclass
class Sampler:
    """Samples ``pid`` every ``interval`` s from ``start`` to ``stop``; ``mark`` names the
    latest sample (e.g. "after warm-up")."""

    pid: int
    interval: float = 0.5
    samples: list[tuple[float, int, int]] = field(default_factory=list)  # (time, rss, fds)
    marks: dict[str, tuple[int, int]] = field(default_factory=dict)

    def __post_init__(self):
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> Sampler:
        self.mark("start")
        self._thread.start()
        return self

    def stop(self) -> None:
        self._done.set()
        self._thread.join()

    def mark(self, name: str) -> None:
        self.marks[name] = self._sample()

    def peak(self) -> tuple[int, int]:
        return max(rss for _, rss, _ in self.samples), max(fds for *_, fds in self.samples)

    def between(self, first: float, last: float) -> list[tuple[float, int, int]]:
        return [s for s in self.samples if first <= s[0] <= last]

    def _sample(self) -> tuple[int, int]:
        rss, fds = rss_and_fds(self.pid)
        self.samples.append((time.monotonic(), rss, fds))
        return rss, fds

    def _run(self) -> None:
        while not self._done.wait(self.interval):
            try:
                self._sample()
            except Exception:  # noqa: BLE001 - the process has ended (psutil's or /proc's error)
                return
