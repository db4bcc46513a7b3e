"""``matchanything serve``: the app on this machine, no network needed."""

from __future__ import annotations

import os
from pathlib import Path

from matchers.imageio import DEFAULT_MAX_PIXELS


def parse_auth(text: str | None) -> tuple[str, str] | None:
    """ "user:password" -> ("user", "password"); None -> no login."""
    if not text:
        return None
    user, separator, password = text.partition(":")
    if not separator or not user or not password:
        raise ValueError("--auth must be USER:PASSWORD")
    return user, password


def launch(
    host: str = "127.0.0.1",
    port: int = 7860,
    auth: str | None = None,
    max_upload_mb: int = 200,
    concurrency: int = 2,
    max_pixels: int = DEFAULT_MAX_PIXELS,
    block: bool = True,
    database: Path | None = None,
):
    """Start the app and print its URL; returns the Blocks (``block`` False keeps it in
    the background, for tests)."""
    os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")  # before gradio is imported
    from .ui import EXAMPLES_DIR, build_demo

    credentials = parse_auth(auth)
    from annotate.store import DEFAULT_DATABASE

    database = Path(database or DEFAULT_DATABASE)
    database.parent.mkdir(parents=True, exist_ok=True)
    demo = build_demo(max_pixels=max_pixels, host=host, database=database)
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
    )
    print(
        f"MatchAnything Studio is running at {demo.local_url}  (Ctrl+C to stop); "
        f"landmarks are kept in {database.resolve()}",
        flush=True,
    )
    if block:
        demo.block_thread()
    return demo
