"""One tracks job per sequence, run here, in a pool of worker processes, or on a Ray
cluster (the same job code; inputs and outputs must be on storage every node sees).

A job may also write a recording of its stages: the interface that starts it passes the
writer (``recorder``, a module-level function, so that workers can unpickle it)."""

from __future__ import annotations

import math
import multiprocessing as mp
import threading
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2

from matchers.imageio import ImageLoadError
from matchers.prepare import IMAGE_SUFFIXES
from matchers.registry import create_matcher, get_info

from .input_limits import image_entries
from .output import write_outputs
from .tracks import (
    JobCancelled,
    TrackConfig,
    TrackResult,
    build_tracks,
    stop_if_cancelled,
    window_pairs,
)
from .video import read_frames

__all__ = [
    "JobCancelled",
    "JobEstimate",
    "PairCosts",
    "TrackJob",
    "count_frames",
    "duration",
    "run_jobs",
]

# Seconds per matched pair of a job on KITTI (13 frames of 1226x370, K = 10: 75 pairs) on
# 2 shared CPU cores: ELoFTR-tiny 155 s for the whole job in the app (224 s for the pipeline
# alone on a busier machine), SIFT 42 s for the pipeline.
MEASURED_PAIR_SECONDS = {"eloftr-tiny": 2.1, "sift": 0.6}
ASSUMED_PAIR_SECONDS = 1.0  # a matcher neither measured nor with a registry ``cpu_seconds``


def count_frames(source: Path) -> int | None:
    """The frames of a sequence (as ``read_frames`` finds them), without decoding any; None
    when a video's header does not say."""
    path = Path(source)
    if path.is_dir():
        if (path / "image_l").is_dir():  # KITTI layout
            path = path / "image_l"
        return sum(p.suffix.lower() in IMAGE_SUFFIXES for p in path.iterdir())
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as archive:
            return len(image_entries(archive, path.name, IMAGE_SUFFIXES))
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            raise ImageLoadError(
                f"{path.name}: not a readable video, image folder or zip of images."
            )
        claimed = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        return claimed if claimed > 0 else None
    finally:
        capture.release()


class PairCosts:
    """Seconds per matched pair by matcher: this process's last finished job of it, else
    the measured figure, else the registry's ``cpu_seconds``, else an assumption."""

    def __init__(self):
        self._last: dict[str, float] = {}
        self._lock = threading.Lock()

    def record(self, matcher: str, seconds: float, pairs: int) -> None:
        if pairs:
            with self._lock:
                self._last[matcher] = seconds / pairs

    def per_pair(self, matcher: str) -> tuple[float, str]:
        """(seconds, where the figure comes from)."""
        with self._lock:
            last = self._last.get(matcher)
        if last is not None:
            return last, f"this server's last {matcher} run"
        if matcher in MEASURED_PAIR_SECONDS:
            return MEASURED_PAIR_SECONDS[matcher], f"measured for {matcher} on KITTI, 2 CPU cores"
        typical = get_info(matcher).cpu_seconds
        if typical:
            return typical, f"{matcher}'s typical time per pair on 2 CPU cores"
        return ASSUMED_PAIR_SECONDS, f"assumed for {matcher} until its first run here"


def duration(seconds: float) -> str:
    """Seconds as "42 s", "3.5 min" or "2.1 h"."""
    if seconds < 90:
        return f"{max(seconds, 1):.0f} s"
    minutes = seconds / 60
    return f"{minutes:.1f} min" if minutes < 120 else f"{minutes / 60:.1f} h"


@dataclass(frozen=True)
class JobEstimate:
    """What a job will do before it starts: ``frames`` in the source (None: the video does
    not say), ``kept`` of them, ``pairs`` to match, and the time at ``per_pair`` s a pair
    (``basis``: where that figure comes from)."""

    frames: int | None
    kept: int | None
    pairs: int | None
    per_pair: float
    basis: str

    @property
    def seconds(self) -> float | None:
        return None if self.pairs is None else self.pairs * self.per_pair

    def line(self) -> str:
        cost = f"{self.per_pair:.1f} s per pair ({self.basis})"
        if self.pairs is None:
            return f"Frames unknown until the video is read; {cost}."
        return (
            f"{self.kept} of {self.frames} frames kept, {self.pairs} frame pairs to match: "
            f"about {duration(self.seconds)} at {cost}."
        )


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

    def estimate(self, costs: PairCosts) -> JobEstimate:
        """Frames, pairs and time of this job, from its source's frame count."""
        per_pair, basis = costs.per_pair(self.matcher)
        frames = count_frames(self.source)
        if frames is None:
            return JobEstimate(None, None, None, per_pair, basis)
        kept = math.ceil(frames / max(self.interval, 1))
        kept = min(kept, self.max_frames) if self.max_frames else kept
        pairs = len(window_pairs(kept, self.config.next_frames))
        return JobEstimate(frames, kept, pairs, per_pair, basis)

    def run(self, progress=None, cancel=None) -> tuple[TrackResult, str]:
        """Build the tracks, write pairs.npz, stats.json and the recording (``recorder``);
        the result and a summary line. ``cancel``: anything with ``is_set()`` (a
        ``threading.Event``); once set, the job raises ``JobCancelled`` at its next check
        (a frame taken by the matcher, a matched pair, a chunk of refined tracks, a stage)."""

        def report(fraction: float, text: str) -> None:
            stop_if_cancelled(cancel)
            if progress is not None:
                progress(fraction, text)

        frames = read_frames(self.source, self.interval, self.max_frames)
        report(0.0, "frames read")
        matcher = create_matcher(self.matcher, **self.matcher_options)
        result = build_tracks(frames, matcher, self.config, report, cancel)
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
        if not result.pairs:
            summary += f"\n  no pair: {result.rejections.reason(self.config)}"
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
