"""A process's resident memory and open file descriptors, sampled in the background
(psutil when installed, else Linux's /proc), and its child processes at each mark."""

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


@dataclass(frozen=True)
class Children:
    live: int
    rss: int  # resident bytes of the live ones
    zombies: int  # ended but not reaped


def children(pid: int) -> Children:
    """``pid``'s child processes, from Linux's /proc."""
    live = rss = zombies = 0
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as stat:
                state, parent = stat.read().rsplit(")", 1)[1].split()[:2]
            if int(parent) != pid:
                continue
            if state == "Z":
                zombies += 1
                continue
            with open(f"/proc/{entry}/status") as status:
                kib = next(int(line.split()[1]) for line in status if line.startswith("VmRSS:"))
        except (OSError, StopIteration, ValueError):
            continue  # ended meanwhile, or a kernel thread
        live, rss = live + 1, rss + kib * 1024
    return Children(live, rss, zombies)


@dataclass
class Sampler:
    """Samples ``pid`` every ``interval`` s from ``start`` to ``stop``; ``mark`` names the
    latest sample (e.g. "after warm-up")."""

    pid: int
    interval: float = 0.5
    samples: list[tuple[float, int, int]] = field(default_factory=list)  # (time, rss, fds)
    marks: dict[str, tuple[int, int]] = field(default_factory=dict)
    children: dict[str, Children] = field(default_factory=dict)  # at each mark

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
        self.children[name] = children(self.pid)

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
