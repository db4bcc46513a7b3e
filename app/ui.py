"""The Gradio app: the Match, Annotate, Evaluate and Tracks tabs in one page.

Each tab lives in its own module (``match_tab``, ``annotate_tab``, ``evaluate_tab``,
``tracks_tab``); this one builds the page and wires the tabs to each other. Each user's
results live in that browser session's ``gr.State``.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import gradio as gr

from annotate.store import DEFAULT_DATABASE
from matchers.imageio import DEFAULT_MAX_PIXELS
from matchers.registry import MatcherCache

from .annotate_tab import add_annotate_tab
from .evaluate_tab import add_evaluate_tab
from .lifecycle import ServerLife
from .match_handlers import MatchHandlers
from .match_tab import EXAMPLES_DIR, add_match_tab
from .sessions import SessionReaper
from .tracks_tab import add_tracks_tab


def build_demo(
    cache: MatcherCache | None = None,
    max_pixels: int = DEFAULT_MAX_PIXELS,
    examples_dir: Path = EXAMPLES_DIR,
    host: str = "127.0.0.1",
    database: Path = DEFAULT_DATABASE,
    *,
    life: ServerLife,
) -> gr.Blocks:
    """The app. ``cache`` holds loaded matchers across sessions (one per process); 3D
    views are served by viser on ``host`` (the app's own interface); landmarks are kept
    in the SQLite ``database``; files go into ``life``'s scratch folder."""
    cache = cache or MatcherCache()
    scratch = tempfile.TemporaryDirectory(prefix="matchanything-exports-", dir=life.folder)
    with gr.Blocks(
        title="MatchAnything Studio", analytics_enabled=False, delete_cache=(900, 3600)
    ) as demo:
        gr.Markdown("## MatchAnything Studio — cross-modality image matching")
        handlers = MatchHandlers(cache, max_pixels, scratch.name, host)
        file0, file1, status, to_annotate = add_match_tab(handlers, examples_dir)
        demo.unload(handlers.session_ended)
        demo.reaper = SessionReaper(demo)
        demo.unload(demo.reaper.closed)
        annotate0, annotate1 = add_annotate_tab(database, cache, scratch.name)
        add_evaluate_tab(database, cache, scratch.name)
        add_tracks_tab(scratch.name, host, life.stopping, life.children)

        to_annotate.click(
            lambda a, b: (
                a,
                b,
                "The pair is sent to the Annotate tab: it opens there in the open "
                "project (or in a new project, matched-pairs).",
            ),
            [file0, file1],
            [annotate0, annotate1, status],
            api_visibility="private",
        )
    demo.scratch = scratch  # the scratch folder lives, and is removed, with the app
    return demo
