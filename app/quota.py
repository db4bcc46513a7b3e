"""A disk quota for the server's scratch folder: an upload that would take the folder past
it is refused (HTTP 413, with a message) before any of it is written."""

from __future__ import annotations

import os
import time
from pathlib import Path

UPLOAD_PATH = "/upload"  # the end of Gradio's upload route (``/gradio_api/upload``)
USAGE_TTL = 1.0  # seconds a measured usage is reused for


def folder_bytes(folder: Path) -> int:
    """Bytes of the regular files under ``folder`` (links not followed)."""
    total = 0
    stack = [str(folder)]
    while stack:
        try:
            entries = list(os.scandir(stack.pop()))
        except OSError:  # removed meanwhile
            continue
        for entry in entries:
            try:
                if entry.is_dir(follow_symlinks=False):
                    stack.append(entry.path)
                elif entry.is_file(follow_symlinks=False):
                    total += entry.stat(follow_symlinks=False).st_size
            except OSError:
                continue
    return total


class ScratchQuota:
    """ASGI middleware: uploads are refused while ``folder`` plus the upload's declared size
    would exceed ``quota_bytes``."""

    def __init__(self, app, folder: Path, quota_bytes: int):
        self.app, self.folder, self.quota = app, Path(folder), quota_bytes
        self._measured = (-float("inf"), 0)

    def usage(self) -> int:
        when, used = self._measured
        if time.monotonic() - when > USAGE_TTL:
            used = folder_bytes(self.folder)
            self._measured = (time.monotonic(), used)
        return used

    async def __call__(self, scope, receive, send):
        if scope["type"] == "http" and scope["method"] == "POST":
            if scope["path"].rstrip("/").endswith(UPLOAD_PATH):
                headers = dict(scope["headers"])
                declared = int(headers.get(b"content-length", b"0") or 0)
                used = self.usage()
                if used + declared > self.quota:
                    await self._refuse(send, used, declared)
                    return
        await self.app(scope, receive, send)

    async def _refuse(self, send, used: int, declared: int) -> None:
        megabytes = 2**20
        detail = (
            f"The server's scratch space is full: {used / megabytes:.0f} MB of "
            f"{self.quota / megabytes:.0f} MB are in use and this upload needs "
            f"{declared / megabytes:.0f} MB more. Try again once other sessions have "
            "ended, or ask the operator to raise --scratch-quota-mb."
        )
        body = detail.encode()  # the page shows the response's text as it is
        await send(
            {
                "type": "http.response.start",
                "status": 413,
                "headers": [(b"content-type", b"text/plain; charset=utf-8")],
            }
        )
        await send({"type": "http.response.body", "body": body})
