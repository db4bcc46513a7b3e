"""The scratch folder's disk quota: an upload that would take it past the quota is refused
with a message before anything is written, and the server keeps serving."""

from __future__ import annotations

import asyncio

import httpx
from helpers import write_pair

from app.quota import ScratchQuota, folder_bytes
from app.server import launch
from app.viewers import free_port


def request(folder, quota: int, path: str, length: int, method: str = "POST"):
    """(status, body) of one request through the quota; the app behind it answers 200."""
    sent = []

    async def app(scope, receive, send):
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": b"ok"})

    async def receive():
        return {"type": "http.request", "body": b"", "more_body": False}

    async def send(message):
        sent.append(message)

    headers = [(b"content-length", str(length).encode())]
    scope = {"type": "http", "method": method, "path": path, "headers": headers}
    asyncio.run(ScratchQuota(app, folder, quota)(scope, receive, send))
    return sent[0]["status"], sent[1]["body"]


def test_uploads_past_the_quota_are_refused_and_others_pass(tmp_path):
    (tmp_path / "session").mkdir()
    (tmp_path / "session" / "upload.png").write_bytes(b"x" * 600)
    (tmp_path / "link").symlink_to(tmp_path / "session" / "upload.png")  # not counted twice
    assert folder_bytes(tmp_path) == 600
    status, body = request(tmp_path, 1000, "/gradio_api/upload", 500)
    assert status == 413 and "scratch space is full" in body.decode()
    assert request(tmp_path, 1000, "/gradio_api/upload", 300) == (200, b"ok")
    assert request(tmp_path, 1000, "/gradio_api/queue/join", 5000) == (200, b"ok")
    assert request(tmp_path, 1000, "/gradio_api/upload", 5000, "GET") == (200, b"ok")


def test_a_full_scratch_folder_refuses_uploads_with_the_message(tmp_path):
    path0, _, _ = write_pair(tmp_path, 64, 48)
    demo = launch(
        port=free_port(), block=False, database=tmp_path / "gt.sqlite", scratch_quota_mb=0
    )
    try:
        with open(path0, "rb") as file:
            refused = httpx.post(
                f"{demo.local_url}gradio_api/upload", files={"files": file}, timeout=30
            )
        assert refused.status_code == 413
        assert "--scratch-quota-mb" in refused.text
        assert httpx.get(demo.local_url, timeout=30).status_code == 200  # still serving
    finally:
        demo.close()
