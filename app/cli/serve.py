"""``matchanything serve``: the browser app."""

from __future__ import annotations

from pathlib import Path

from annotate.store import DEFAULT_DATABASE
from matchers.imageio import DEFAULT_MAX_PIXELS

from .common import add_device_option, resolved_device


def add_parser(commands) -> None:
    serve = commands.add_parser("serve", help="start the browser app on this machine")
    serve.add_argument(
        "--host", default="127.0.0.1", help="interface to bind (default: local only)"
    )
    serve.add_argument("--port", type=int, default=7860)
    serve.add_argument("--auth", metavar="USER:PASSWORD", help="require a login")
    serve.add_argument("--max-upload-mb", type=int, default=200, help="largest accepted upload")
    serve.add_argument(
        "--scratch-quota-mb",
        type=int,
        default=4096,
        help="refuse uploads once the scratch folder holds this much",
    )
    serve.add_argument("--concurrency", type=int, default=2, help="requests computed at once")
    serve.add_argument(
        "--max-pixels", type=int, default=DEFAULT_MAX_PIXELS, help="refuse larger images"
    )
    serve.add_argument(
        "--db", type=Path, default=DEFAULT_DATABASE, help="where landmarks are kept (SQLite)"
    )
    add_device_option(serve)
    serve.set_defaults(run=run)


def run(args) -> int:
    from ..server import launch

    launch(
        args.host,
        args.port,
        args.auth,
        args.max_upload_mb,
        args.concurrency,
        args.max_pixels,
        database=args.db,
        device=resolved_device(args),
        scratch_quota_mb=args.scratch_quota_mb,
    )
    return 0
