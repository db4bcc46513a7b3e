"""Tracks job control without the app: what each pair test rejected and the advice built
from it, cancellation inside the matching and refinement loops, the estimate before a run,
and the server's job queue (limits, places in line, cancel, session end)."""

import json
import threading
import time
import zipfile

import cv2
import numpy as np
import pytest
from test_tracks import synthetic_video

import pretrain.tracks as tracks_module
from matchers.types import Matches
from pretrain.job_queue import JobQueue, SessionBusy
from pretrain.jobs import MEASURED_PAIR_SECONDS, JobCancelled, PairCosts, TrackJob, count_frames
from pretrain.tracks import (
    TrackConfig,
    Tracks,
    build_tracks,
    refine_in_chunks,
    screen_pairs,
    window_pairs,
)
from pretrain.video import Frames


def moving_tracks(count: int = 50, shift: float = 40.0, frame_indices=(0, 30)):
    """``count`` tracks seen in every frame, each frame ``shift`` px right of the last."""
    rng = np.random.default_rng(0)
    start = rng.uniform(0, 400, (count, 2))
    views = len(frame_indices)
    points = np.stack([start + [shift * v, 0.0] for v in range(views)], 1).reshape(-1, 2)
    tracks = Tracks(
        np.repeat(np.arange(count), views),
        np.tile(np.arange(views), count),
        points,
        np.ones(count * views),
        np.zeros((count * views, 2)),
    )
    frames = Frames((np.zeros((8, 8, 3), np.uint8),) * views, tuple(frame_indices), ("f",) * views)
    return tracks, frames


@pytest.mark.parametrize(
    ("test", "settings", "closest", "advice", "advised"),
    [
        ("gap", {"min_frame_gap": 40}, 30, "frames apart (D) 29", {"min_frame_gap": 29}),
        ("covisible", {"min_covisible": 60}, 50, "co-visible tracks (M) 50", {"min_covisible": 50}),
        ("motion", {"min_motion": 55}, 40.0, "mean motion (P) 40 px", {"min_motion": 40.0}),
    ],
)
def test_each_test_counts_its_rejections_and_the_advice_lets_the_pair_pass(
    test, settings, closest, advice, advised
):
    tracks, frames = moving_tracks()  # 50 tracks, 30 frames apart, moving 40 px
    config = TrackConfig(**{"min_covisible": 40, **settings})
    pairs, rejections = screen_pairs(tracks, frames, config)
    assert pairs == [] and rejections.candidates == 1
    expected = {"gap": 0, "covisible": 0, "motion": 0, "verification": 0} | {test: 1}
    assert rejections.rejected == expected
    assert rejections.closest[test] == pytest.approx(closest)
    assert rejections.advice == advised and f"Try {advice}." in rejections.reason(config)
    (pair,) = screen_pairs(tracks, frames, TrackConfig(**{**config.__dict__, **advised}))[0]
    assert pair.covisible == 50  # the advised setting lets the pair pass


@pytest.mark.parametrize("covisible", [60, 100], ids=["F check rejects", "co-visibility rejects"])
def test_the_advice_lets_the_closest_candidate_pass_every_test(covisible):
    tracks, frames = moving_tracks(count=60)
    points = tracks.points.reshape(60, 2, 2)  # (track, view, xy)
    points[20:, 1] = np.random.default_rng(1).uniform(0, 400, (40, 2))  # 40 wrong matches
    config = TrackConfig(min_covisible=covisible)
    pairs, rejections = screen_pairs(tracks, frames, config)
    assert pairs == [] and rejections.closest.get("covisible", 60) == 60
    # Not M = 60 (the most co-visible): its F fit keeps about 20 inliers, which M/2 must not
    # exceed; the candidate is fitted for the advice even when co-visibility rejected it.
    advised = rejections.advice["min_covisible"]
    assert 41 <= advised < 60 and f"Try co-visible tracks (M) {advised}." in rejections.reason(
        config
    )
    assert len(screen_pairs(tracks, frames, TrackConfig(min_covisible=advised))[0]) == 1


def test_counts_follow_the_order_of_the_tests_and_stats_record_them():
    # Frames 0, 10, 40: (0, 1) is 10 apart, (0, 2) and (1, 2) pass the gap; few tracks.
    tracks, frames = moving_tracks(count=6, frame_indices=(0, 10, 40))
    config = TrackConfig(min_frame_gap=20, min_covisible=4, min_motion=1)
    pairs, rejections = screen_pairs(tracks, frames, config)
    assert pairs == [] and rejections.candidates == 3
    # 6 matches are too few for a fundamental matrix: the fit fails, 0 inliers.
    assert rejections.rejected == {"gap": 1, "covisible": 0, "motion": 0, "verification": 2}
    assert rejections.closest == {"gap": 10, "verification": 0} and rejections.advice == {}
    reason = rejections.reason(config)
    assert "the gap test rejected 1 (at most 20 frames apart" in reason
    assert "the F check rejected 2 (fewer than 2 inliers" in reason
    assert "Try" not in reason  # no setting rescues a failed fit
    result = tracks_module.TrackResult(frames, config, {}, [], tracks, pairs, {}, rejections)
    stats = json.loads(json.dumps(result.stats()))
    assert stats["pair_rejections"]["rejected"]["verification"] == 2


def test_gap_rejecting_everything_suggests_more_frames():
    tracks, frames = moving_tracks(frame_indices=(0, 4, 8))
    config = TrackConfig(min_frame_gap=20, min_covisible=10)
    _, rejections = screen_pairs(tracks, frames, config)
    assert rejections.rejected["gap"] == 3
    reason = rejections.reason(config)
    assert "the gap test rejected 3 (at most 20 frames apart)" in reason
    assert "frames apart (D) 7" in reason and "keep more frames" in reason


class CountingMatcher:
    """Stands in for a matcher: describes every frame first (as SIFT does), then takes
    each pair's frames and matches them (as ``Matcher.match_pairs`` does), calling
    ``progress`` after each; counts what it did."""

    def __init__(self):
        self.described, self.matched = 0, 0

    def match_pairs(self, images, pairs, progress=None):
        for index in range(len(images)):
            images[index]
            self.described += 1
        found = {}
        for i, j in pairs:
            images[i], images[j]
            found[(i, j)] = Matches(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))
            self.matched += 1
            progress(self.matched / len(pairs), f"matched images {i} and {j}")
        return found


def test_cancel_is_polled_while_describing_frames_and_after_each_pair():
    frames = Frames((np.zeros((8, 8, 3), np.uint8),) * 6, tuple(range(6)), ("f",) * 6)
    cancel = threading.Event()
    matcher = CountingMatcher()

    def progress(fraction, text):
        if "matched images" in text:
            cancel.set()  # pressed Cancel while the first pair was matched

    with pytest.raises(JobCancelled):
        build_tracks(frames, matcher, TrackConfig(next_frames=2), progress, cancel)
    assert matcher.described == 6 and matcher.matched == 1
    early = CountingMatcher()
    with pytest.raises(JobCancelled):
        build_tracks(frames, early, TrackConfig(), None, cancel)
    assert early.described == 0  # stopped before it described the first frame


def test_cancel_is_polled_between_chunks_of_refined_tracks(monkeypatch):
    tracks, frames = moving_tracks(count=7, frame_indices=(0, 1))
    frames = Frames((np.zeros((60, 600, 3), np.uint8),) * 2, (0, 1), ("a", "b"))
    monkeypatch.setattr(tracks_module, "REFINE_CHUNK", 3)
    refined = []
    monkeypatch.setattr(
        tracks_module,
        "refine_tracks",
        lambda part, *_: refined.append(part.count) or part,
    )
    whole = refine_in_chunks(tracks, frames, TrackConfig(), lambda *_: None, None)
    assert len(refined) == 3 and whole.count == 7  # chunks of 3, 3 and 1 tracks
    refined.clear()
    cancel = threading.Event()
    with pytest.raises(JobCancelled):
        refine_in_chunks(tracks, frames, TrackConfig(), lambda *_: cancel.set(), cancel)
    assert len(refined) == 1


def test_the_estimate_counts_the_frames_and_pairs_the_run_matches(tmp_path):
    synthetic_video(tmp_path, count=9)
    archive = tmp_path / "frames.zip"
    with zipfile.ZipFile(archive, "w") as handle:
        for path in sorted(tmp_path.glob("*.png")):
            handle.write(path, path.name)
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (320, 240))
    for path in sorted(tmp_path.glob("*.png")):
        writer.write(cv2.imread(str(path)))
    writer.release()
    assert count_frames(tmp_path) == count_frames(archive) == count_frames(video) == 9
    config = TrackConfig(next_frames=3, min_frame_gap=1, min_covisible=10, min_motion=1)
    job = TrackJob(archive, tmp_path / "out", "sift", config=config, interval=2, max_frames=4)
    costs = PairCosts()
    estimate = job.estimate(costs)
    assert (estimate.frames, estimate.kept, estimate.pairs) == (9, 4, 6)
    assert estimate.per_pair == MEASURED_PAIR_SECONDS["sift"] and "measured" in estimate.basis
    assert estimate.line().startswith("4 of 9 frames kept, 6 frame pairs to match: about")
    result, _ = job.run()
    assert result.stats()["matched_pairs"] == estimate.pairs and len(result.frames) == 4
    costs.record("sift", 3.0, 6)
    again = job.estimate(costs)
    assert again.per_pair == 0.5 and "last sift run" in again.basis and again.seconds == 3.0
    assert len(window_pairs(13, 10)) == 75  # KITTI's 51 frames, every 4th, next 10


def test_the_queue_runs_at_most_its_limit_one_per_session_and_shows_places():
    stopping = threading.Event()
    jobs = JobQueue(limit=2, stopping=stopping)
    a, b, c, d = (jobs.join(name) for name in "abcd")
    assert [t.wait(0) for t in (a, b, c, d)] == [True, True, False, False]
    assert [t.ahead for t in (a, b, c, d)] == [0, 0, 1, 2] and jobs.counts() == (2, 2)
    with pytest.raises(SessionBusy, match="already has a tracks job"):
        jobs.join("c")  # one job per session, waiting or running
    jobs.leave(a)
    assert c.wait(0) and d.ahead == 1 and jobs.counts() == (2, 1)
    assert jobs.cancel("d") and d.is_set() and not d.wait(0)  # leaves the line
    assert jobs.counts() == (2, 0) and not jobs.cancel("nobody")
    assert jobs.cancel("b") and b.is_set() and not c.is_set()  # stops at its next check
    stopping.set()  # the server stops: every job is cancelled
    assert c.is_set()
    with pytest.raises(ValueError):
        JobQueue(limit=0)


def test_a_waiting_job_starts_when_a_slot_frees_and_a_cancelled_one_stops_waiting():
    jobs = JobQueue(limit=1)
    first = jobs.join("first")
    second = jobs.join("second")
    started = {}

    def wait_turn(ticket, name):
        began = time.monotonic()
        started[name] = (ticket.wait(10), time.monotonic() - began)

    waiter = threading.Thread(target=wait_turn, args=(second, "second"))
    waiter.start()
    time.sleep(0.2)
    jobs.leave(first)  # the first job ended
    waiter.join()
    assert started["second"][0] and started["second"][1] < 2
    third = jobs.join("third")
    waiter = threading.Thread(target=wait_turn, args=(third, "third"))
    waiter.start()
    time.sleep(0.2)
    jobs.cancel("third")  # its session ended (or it pressed Cancel) while it waited
    waiter.join()
    assert started["third"][0] is False and started["third"][1] < 2
    with jobs.place("fourth") as fourth:
        assert fourth.ahead == 1
    assert jobs.counts() == (1, 0)  # ``place`` leaves however its work ends
