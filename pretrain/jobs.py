"""One tracks job per sequence, run here, in a pool of worker processes, or on a Ray
cluster (the same job code; inputs and outputs must be on storage every node sees).

A job may also write a recording of its stages: the interface that starts it passes the
writer (``recorder``, a module-level function, so that workers can unpickle it)."""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from matchers.registry import create_matcher

from .output import write_outputs
from .tracks import TrackConfig, TrackResult, build_tracks
from .video import read_frames


class JobCancelled(RuntimeError):
    """The job was stopped from outside (its ``cancel`` event was set)."""


@dataclass(frozen=True)
class TrackJob:
    """Everything one sequence needs; picklable, so workers can run it."""

    source: Path
    out: Path
    matcher: str
    matcher_options: dict = field(default_factory=dict)
    config: TrackConfig = TrackConfig()
    interval: int = 4
    max_frames: int | None = None
    recorder: Callable[[TrackResult, Path], Path] | None = None  # (result, folder) -> file

    def run(self, progress=None, cancel=None) -> tuple[TrackResult, str]:
        """Build the tracks, write pairs.npz, stats.json and the recording (``recorder``);
        the result and a summary line. ``cancel``: anything with ``is_set()`` (a
        ``threading.Event``); once set, the job raises ``JobCancelled`` at its next step
        (a matched pair, a stage)."""

        def report(fraction: float, text: str) -> None:
            if cancel is not None and cancel.is_set():
                raise JobCancelled(f"{self.source.name}: the tracks job was cancelled")
            if progress is not None:
                progress(fraction, text)

        frames = read_frames(self.source, self.interval, self.max_frames)
        report(0.0, "frames read")
        result = build_tracks(
            frames, create_matcher(self.matcher, **self.matcher_options), self.config, report
        )
        report(0.96, "writing outputs")
        written = list(write_outputs(result, self.out))
        if self.recorder is not None:
            written.append(self.recorder(result, self.out))
        stats = result.stats()
        summary = (
            f"{self.source.name}: {stats['frames']} frames, {stats['tracks']} tracks "
            f"(mean length {stats['mean_track_length']:.2f}), {stats['selected_pairs']} pairs "
            f"-> {', '.join(str(p) for p in written)}"
        )
        return result, summary


def _run(job: TrackJob) -> str:
    return job.run()[1]


def run_jobs(jobs: list[TrackJob], workers: int = 1, ray_address: str | None = None, progress=None):
    """Summaries of the jobs as they finish (sequences are independent).

    ``progress(fraction, text)`` follows the stages of each job run in this process.

    ``ray_address``: "local" starts a Ray instance on this machine with ``workers`` CPUs;
    any other value is passed to ``ray.init`` (e.g. "auto" for the cluster this machine
    belongs to); None uses a local process pool of ``workers``.
    """
    if ray_address:
        yield from _run_on_ray(jobs, workers, ray_address)
        return
    if workers <= 1 or len(jobs) == 1:
        for job in jobs:
            yield job.run(progress)[1]
        return
    with mp.get_context("spawn").Pool(workers) as pool:
        yield from pool.imap_unordered(_run, jobs)


def _run_on_ray(jobs: list[TrackJob], workers: int, address: str):
    try:
        import ray
    except ImportError:
        raise RuntimeError(
            "Ray is not installed: pip install 'matchanything-studio[cluster]'"
        ) from None
    started = not ray.is_initialized()
    if started:
        if address == "local":
            ray.init(num_cpus=max(workers, 1), include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    try:
        remote = ray.remote(_run)
        pending = [remote.remote(job) for job in jobs]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        if started:
            ray.shutdown()
