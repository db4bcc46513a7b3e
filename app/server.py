"""``matchanything serve``: the app on this machine, no network needed."""

from __future__ import annotations

import os
import socket
from pathlib import Path

from starlette.middleware import Middleware

from matchers.imageio import DEFAULT_MAX_PIXELS

from .lifecycle import ServerLife
from .memory import limit_malloc_arenas
from .quota import ScratchQuota


def parse_auth(text: str | None) -> tuple[str, str] | None:
    """ "user:password" -> ("user", "password"); None -> no login."""
    if not text:
        return None
    user, separator, password = text.partition(":")
    if not separator or not user or not password:
        raise ValueError("--auth must be USER:PASSWORD")
    return user, password


# The page's few style fixes: file names in full, a compact summary that scrolls its details
# (so the fusion stays on the first screen), example thumbnails with their captions below,
# and the gallery and the Annotate views under their floating labels, not behind them.
APP_CSS = """
:is(#file0, #file1, #annotate_file0, #annotate_file1) tr.file { display: flex; flex-wrap: wrap; }
:is(#file0, #file1, #annotate_file0, #annotate_file1) .filename {
  flex: 1 0 100%; overflow: visible; }
:is(#file0, #file1, #annotate_file0, #annotate_file1) .stem {
  white-space: normal; overflow-wrap: anywhere; overflow: visible; }
#info { max-height: 10.5em; overflow-y: auto; line-height: 1.5; }
#info p { margin: 0; }
#examples .fixed-height { min-height: 0; }
#examples .grid-wrap { padding-top: 32px; }
#view0 .image-container, #view1 .image-container { padding-top: 30px; }
#examples .thumbnail-item { aspect-ratio: auto; height: auto; }
#examples .thumbnail-item img { height: 64px; object-fit: contain; }
li[data-testid="dropdown-option"][aria-label*="weights missing"] { opacity: 0.5; }
#examples .caption-label { position: static; white-space: normal; max-width: 100%;
                           border: none; background: none; }
"""


def check_port(host: str, port: int) -> None:
    """An OSError naming the fix when ``port`` of ``host`` is taken (Gradio's own message
    talks about its environment variable and ``launch()``)."""
    with socket.socket() as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT is no owner
        try:
            probe.bind((host, port))
        except OSError as error:
            raise OSError(f"port {port} is in use; pick another with --port") from error


def launch(
    host: str = "127.0.0.1",
    port: int = 7860,
    auth: str | None = None,
    max_upload_mb: int = 200,
    concurrency: int = 2,
    max_pixels: int = DEFAULT_MAX_PIXELS,
    block: bool = True,
    database: Path | None = None,
    device: str | None = None,
    scratch_quota_mb: int = 4096,
):
    """Start the app and print its URL; returns the Blocks (``block`` False keeps it in
    the background, for tests; True serves until SIGTERM or SIGINT, then stops cleanly:
    see ``lifecycle``). Networks run on ``device`` (None: the CPU); uploads that would take
    the scratch folder past ``scratch_quota_mb`` are refused."""
    os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")  # before gradio is imported
    limit_malloc_arenas()  # before the request threads start
    credentials = parse_auth(auth)
    check_port(host, port)
    life = ServerLife()  # also sweeps the scratch folders of killed servers
    if block:
        life.catch_signals()  # a stop signal from here on is a clean stop
    # Gradio's uploads and cache go into the scratch folder too (read when it is imported).
    os.environ.setdefault("GRADIO_TEMP_DIR", str(life.folder / "gradio"))
    from annotate.store import DEFAULT_DATABASE
    from matchers.registry import MatcherCache

    from .ui import EXAMPLES_DIR, build_demo

    database = Path(database or DEFAULT_DATABASE)
    database.parent.mkdir(parents=True, exist_ok=True)
    demo = build_demo(
        MatcherCache(device=device),
        max_pixels=max_pixels,
        host=host,
        database=database,
        life=life,
    )
    demo.queue(default_concurrency_limit=concurrency, max_size=64)
    demo.launch(
        server_name=host,
        server_port=port,
        auth=credentials,
        max_file_size=f"{max_upload_mb}mb",
        allowed_paths=[str(EXAMPLES_DIR)],
        show_error=True,
        prevent_thread_lock=True,
        quiet=True,
        footer_links=["api"],
        css=APP_CSS,
        app_kwargs={
            "middleware": [
                Middleware(ScratchQuota, folder=life.folder, quota_bytes=scratch_quota_mb * 2**20)
            ]
        },
    )
    print(
        f"MatchAnything Studio is running at {demo.local_url}  (Ctrl+C to stop); "
        f"landmarks are kept in {database.resolve()}",
        flush=True,
    )
    if block:
        life.serve(demo)  # until SIGTERM or SIGINT, then a clean stop
    return demo
