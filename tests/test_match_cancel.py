"""Cancelling a running match: the Cancel button and a closed page stop it at its next
progress report, and the session's earlier result stays."""

from __future__ import annotations

import threading
import time

import gradio as gr
import pytest
from helpers import write_pair

from app.match_handlers import MatchHandlers
from matchers.base import COMMON_CONF, Matcher
from matchers.types import Matches


class SlowMatcher(Matcher):
    """Reports progress every 20 ms for up to ``steps`` steps, then finds nothing."""

    DEFAULT_CONF = COMMON_CONF

    def __init__(self, steps: int):
        super().__init__()
        self.steps, self.done = steps, 0

    def _match(self, image0, image1):
        return Matches.empty()

    def _match_reporting(self, image0, image1, progress):
        for step in range(self.steps):
            progress(step / self.steps, "slow")
            self.done = step + 1
            time.sleep(0.02)
        return Matches.empty()


class OneMatcher:
    def __init__(self, matcher):
        self.matcher = matcher

    def get(self, name, **options):
        return self.matcher


class Request:
    def __init__(self, session: str):
        self.session_hash, self.headers = session, {}


def run_in_thread(handlers, paths, request):
    result = {}

    def target():
        try:
            result["value"] = handlers.match(
                *map(str, paths),
                "sift",
                prealign="none",
                progress=lambda *a, **k: None,
                request=request,
            )
        except gr.Error as error:
            result["error"] = error

    thread = threading.Thread(target=target)
    thread.start()
    return thread, result


def wait_until_running(handlers):
    deadline = time.monotonic() + 30
    while handlers.runs.running() == 0:
        assert time.monotonic() < deadline, "the match never started"
        time.sleep(0.01)


@pytest.mark.parametrize("how", ["button", "session end"])
def test_a_running_match_stops_at_its_next_report(tmp_path, how):
    paths = write_pair(tmp_path, 160, 120)[:2]
    slow = SlowMatcher(steps=1500)  # 30 s if nobody stops it
    handlers = MatchHandlers(OneMatcher(slow), 10_000_000, str(tmp_path), "127.0.0.1")
    thread, result = run_in_thread(handlers, paths, None)
    wait_until_running(handlers)
    start = time.monotonic()
    if how == "button":
        assert handlers.cancel().startswith("⏹ Cancelling")
    else:
        handlers.session_ended(None)
    thread.join(timeout=10)
    assert not thread.is_alive() and time.monotonic() - start < 2
    assert "cancelled" in result["error"].message and slow.done < slow.steps
    assert handlers.cancel() == "Nothing is running." and handlers.runs.running() == 0


def test_cancel_from_the_page_keeps_the_previous_result_and_other_sessions_run(tmp_path):
    paths = write_pair(tmp_path, 160, 120)[:2]
    slow = SlowMatcher(steps=50)
    handlers = MatchHandlers(OneMatcher(slow), 10_000_000, str(tmp_path), "127.0.0.1")
    mine, theirs = Request("mine"), Request("theirs")
    thread, result = run_in_thread(handlers, paths, mine)
    other, other_result = run_in_thread(handlers, paths, theirs)
    while handlers.runs.running() < 2:
        time.sleep(0.01)
    assert handlers.cancel(mine).startswith("⏹ Cancelling")
    thread.join(timeout=10)
    other.join(timeout=10)
    outcome, status, *views = result["value"]
    assert status.startswith("⏹ **Cancelled.**") and outcome == gr.skip()
    assert all(view == gr.skip() for view in views)
    assert other_result["value"][0] is not None  # the other session's match finished
