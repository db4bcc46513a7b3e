"""A closed session's state is released after a short grace, not after Gradio's hour; a
session that is still in use keeps it."""

from __future__ import annotations

import datetime
import time

import gradio as gr
from gradio_client import Client

from app.sessions import SessionReaper
from app.viewers import free_port


def served(grace_s: float):
    """A tiny app whose session state records its deletion; (demo, url, deleted list)."""
    deleted = []
    with gr.Blocks() as demo:
        state = gr.State(None, delete_callback=lambda value: deleted.append(value))
        out = gr.Textbox()
        gr.Button().click(lambda: ("payload", "stored"), None, [state, out], api_name="store")
        reaper = SessionReaper(demo, grace_s)
        demo.unload(reaper.closed)
    demo.launch(server_port=free_port(), prevent_thread_lock=True, quiet=True)
    return demo, demo.local_url, deleted


def wait_for(condition, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.1)
    return condition()


def test_a_closed_session_is_released_after_the_grace():
    demo, url, deleted = served(grace_s=0.5)
    try:
        client = Client(url, verbose=False)
        assert client.predict(api_name="/store") == "stored"
        session = client.session_hash
        assert session in demo.state_holder
        client.close()
        assert wait_for(lambda: deleted == ["payload"], 20)
        assert wait_for(lambda: session not in demo.state_holder, 5)
    finally:
        demo.close()


def test_a_session_used_after_its_close_keeps_its_state():
    demo, url, deleted = served(grace_s=60)
    try:
        client = Client(url, verbose=False)
        client.predict(api_name="/store")
        session, holder = client.session_hash, demo.state_holder
        reaper = SessionReaper(demo)
        used = holder.time_last_used[session]
        reaper.release(session, closed_at=used - datetime.timedelta(seconds=1))
        assert deleted == [] and session in holder  # the page came back: kept
        reaper.release(session, closed_at=datetime.datetime.now())
        assert deleted == ["payload"] and session not in holder
        client.close()
    finally:
        demo.close()


def test_handing_memory_back_starts_no_process(monkeypatch):
    """A release runs often; looking the C library up must not start ``ldconfig`` each time
    (a zombie per release on a busy server)."""
    import subprocess

    from app import memory

    def no_process(*args, **kwargs):
        raise AssertionError(f"started a process: {args}")

    memory._libc.cache_clear()
    monkeypatch.setattr(subprocess, "Popen", no_process)
    memory.give_back_memory()
    memory.limit_malloc_arenas()
    assert memory._libc() is not None and hasattr(memory._libc(), "malloc_trim")
