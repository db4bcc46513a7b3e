"""The model cache: run-time options never reload a model, and a slow load blocks only the
requests waiting for that model."""

import threading

import pytest
from helpers import write_pair

from app.match_handlers import MatchHandlers
from matchers import registry
from matchers.registry import MatcherCache
from matchers.weights import WeightsError


def no_progress(*_args, **_kwargs):
    pass


def test_run_time_options_share_one_loaded_model():
    cache = MatcherCache()
    first = cache.get("eloftr-tiny", resize_max=640)
    second = cache.get("eloftr-tiny", resize_max=320, match_threshold=0.3, max_matches=100)
    assert cache.loads == 1 and second.model is first.model
    assert (second.conf["resize_max"], second.conf["max_matches"]) == (320, 100)
    assert first.conf["resize_max"] == 640  # a configured copy, not the cached one changed
    cache.get("eloftr-tiny", fuse_repvgg=False)  # read at build time: a second model
    assert cache.loads == 2


def test_changing_the_match_tab_sliders_loads_no_model_again(tmp_path):
    path0, path1, _ = write_pair(tmp_path, 320, 240)
    cache = MatcherCache()
    handlers = MatchHandlers(cache, 10_000_000, str(tmp_path), "127.0.0.1")
    for resize, threshold, cap in ((640, 0.1, 2000), (320, 0.3, 50), (512, 0.0, 0)):
        outcome, *_ = handlers.match(
            str(path0),
            str(path1),
            "eloftr-tiny",
            resize_max=resize,
            match_threshold=threshold,
            max_matches=cap,
            progress=no_progress,
        )
        assert outcome.settings.matcher_options["resize_max"] == resize
        assert cap == 0 or len(outcome.matches) <= cap
    assert cache.loads == 1


def test_a_slow_load_does_not_block_another_sessions_request(monkeypatch):
    release, started = threading.Event(), threading.Event()
    build = registry.create_matcher

    def slow_for_one(name, **options):
        if name == "orb":
            started.set()
            assert release.wait(30)
        return build(name, **options)

    monkeypatch.setattr(registry, "create_matcher", slow_for_one)
    cache = MatcherCache()
    slow = threading.Thread(target=cache.get, args=("orb",))
    slow.start()
    assert started.wait(10)
    try:
        done = threading.Event()
        fast = threading.Thread(target=lambda: (cache.get("sift"), done.set()))
        fast.start()
        assert done.wait(10), "a load of another model waited for the slow one"
    finally:
        release.set()
        slow.join(30)
    assert cache.loads == 2 and cache.get("orb") is cache.get("orb")


def test_a_failed_load_is_not_cached(monkeypatch, tmp_path):
    monkeypatch.setenv("MATCHANYTHING_CACHE", str(tmp_path))
    monkeypatch.delenv("MATCHANYTHING_ELOFTR_WEIGHTS", raising=False)
    cache = MatcherCache()
    with pytest.raises(WeightsError, match="not found"):
        cache.get("matchanything-eloftr")
    with pytest.raises(WeightsError, match="not found"):
        cache.get("matchanything-eloftr")
    assert cache.loads == 2


def test_the_cache_is_bounded_in_bytes_of_loaded_networks():
    tiny = registry.create_matcher("eloftr-tiny").memory_bytes()
    assert tiny > 1_000_000 and registry.create_matcher("sift").memory_bytes() == 0
    cache = MatcherCache(capacity=10, max_bytes=int(1.5 * tiny))
    first = cache.get("eloftr-tiny")
    cache.get("sift")
    assert cache.held_bytes() == tiny  # a classical matcher costs nothing
    cache.get("eloftr-tiny", fuse_repvgg=False)  # a second network: over the bound
    assert cache.held_bytes() <= 1.5 * tiny and cache.loads == 3
    assert cache.get("eloftr-tiny") is not first  # the least recently used network went
    alone = MatcherCache(max_bytes=1)
    kept = alone.get("eloftr-tiny")
    assert alone.get("eloftr-tiny") is kept  # the newest entry stays, whatever its size
