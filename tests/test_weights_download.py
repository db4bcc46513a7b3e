"""``matchanything weights``: downloads from a local server that speaks the Hugging Face hub's
file protocol (HEAD with ETag / X-Repo-Commit / Content-Length, GET with Range), serving the
reference fixtures. Nothing here touches the network or the user's cache."""

from __future__ import annotations

import dataclasses
import hashlib
import io
import socket
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest
import torch

from app.cli import main
from matchers import hub
from matchers.eloftr import ELoFTRMatcher
from matchers.registry import REGISTRY
from matchers.weight_sources import get_source
from matchers.weights import WeightsError, convert_checkpoint

REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "fixtures" / "reference"
CHECKPOINT = REFERENCE / "eloftr_random.ckpt"
COMMIT = "0123456789abcdef0123456789abcdef01234567"
REDUCED_VIT = {"vit": {"dim": 384, "depth": 2, "heads": 6}, "medium_dim": 32}


class HubServer(ThreadingHTTPServer):
    """``files``: URL path (with ``{rev}`` for the revision) -> bytes. ``cut_once``: paths
    whose first GET stops halfway; ``advertised``: paths -> the sha256 announced instead of
    the real one; ``log``: (method, path, Range header) of every request."""

    daemon_threads = True

    def __init__(self):
        super().__init__(("127.0.0.1", 0), HubHandler)
        self.files: dict[str, bytes] = {}
        self.cut_once: set[str] = set()
        self.advertised: dict[str, str] = {}
        self.log: list[tuple[str, str, str | None]] = []

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}"

    def lookup(self, path: str) -> tuple[str, bytes] | None:
        parts = path.split("/")
        for pattern, body in self.files.items():
            wanted = pattern.split("/")
            if len(wanted) == len(parts) and all(
                w == p or w == "{rev}" for w, p in zip(wanted, parts, strict=True)
            ):
                return pattern, body
        return None


class HubHandler(BaseHTTPRequestHandler):
    server: HubServer

    def log_message(self, *args):
        pass

    def _headers(self, pattern: str, body: bytes, status: int, length: int, extra=()):
        self.send_response(status)
        sha = self.server.advertised.get(pattern) or hashlib.sha256(body).hexdigest()
        self.send_header("ETag", f'"{sha}"')
        self.send_header("X-Repo-Commit", COMMIT)
        self.send_header("Accept-Ranges", "bytes")
        self.send_header("Content-Length", str(length))
        for key, value in extra:
            self.send_header(key, value)
        self.end_headers()

    def _find(self):
        self.server.log.append((self.command, self.path, self.headers.get("Range")))
        found = self.server.lookup(self.path)
        if found is None:
            self.send_response(404)
            self.send_header("X-Error-Code", "EntryNotFound")
            self.send_header("Content-Length", "0")
            self.end_headers()
        return found

    def do_HEAD(self):
        found = self._find()
        if found:
            self._headers(*found, 200, len(found[1]))

    def do_GET(self):
        found = self._find()
        if not found:
            return
        pattern, body = found
        start = 0
        if self.headers.get("Range"):
            start = int(self.headers["Range"].removeprefix("bytes=").split("-")[0])
            span = f"bytes {start}-{len(body) - 1}/{len(body)}"
            self._headers(pattern, body, 206, len(body) - start, [("Content-Range", span)])
        else:
            self._headers(pattern, body, 200, len(body))
        if pattern in self.server.cut_once:
            self.server.cut_once.discard(pattern)
            self.wfile.write(body[start : start + (len(body) - start) // 2])
            self.wfile.flush()
            self.connection.shutdown(socket.SHUT_RDWR)
            self.close_connection = True
            return
        self.wfile.write(body[start:])


@pytest.fixture
def server(tmp_path, monkeypatch):
    """The local hub as $HF_ENDPOINT, a fresh cache folder and huggingface_hub home."""
    hub_server = HubServer()
    thread = threading.Thread(target=hub_server.serve_forever, daemon=True)
    thread.start()
    monkeypatch.setenv("HF_ENDPOINT", hub_server.url)
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf_home"))
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    monkeypatch.setenv("MATCHANYTHING_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("MATCHANYTHING_ELOFTR_WEIGHTS", raising=False)
    yield hub_server
    hub_server.shutdown()
    hub_server.server_close()


@pytest.fixture(scope="module")
def eloftr_file(tmp_path_factory) -> bytes:
    """The reference ELoFTR weights as the mirror publishes them: one safetensors file."""
    if not CHECKPOINT.exists():
        pytest.skip(f"reference fixtures not found at {REFERENCE}")
    path = tmp_path_factory.mktemp("mirror") / "model.safetensors"
    convert_checkpoint(CHECKPOINT, path)
    return path.read_bytes()


def hub_path(name: str) -> str:
    entry = get_source(name)
    return f"/{entry.repo_id}/resolve/{{rev}}/{entry.filename}"


def test_download_with_progress_installs_a_file_the_matcher_loads(server, eloftr_file):
    server.files[hub_path("eloftr")] = eloftr_file
    assert REGISTRY["matchanything-eloftr"].missing_weights() is not None
    reports = []
    path = hub.download("eloftr", lambda fraction, text: reports.append((fraction, text)))
    assert path == hub.cache_folder() / "matchanything_eloftr.safetensors"
    assert reports and reports[-1][0] == 1.0 and "eloftr" in reports[-1][1]
    assert all(a <= b for (a, _), (b, _) in zip(reports, reports[1:], strict=False))
    record = hub.read_manifest()[path.name]
    assert record["sha256"] == hashlib.sha256(eloftr_file).hexdigest()
    assert hub.status(get_source("eloftr")).state == "installed"
    assert not (hub.cache_folder() / hub.STAGING / "eloftr").exists()
    # The matcher finds the download in the cache and matches as with the original file.
    assert REGISTRY["matchanything-eloftr"].missing_weights() is None
    io_ = torch.load(REFERENCE / "eloftr_io.pt", weights_only=True)
    grey = [(io_[k][0, 0].numpy() * 255).round().astype(np.uint8) for k in ("image0", "image1")]
    options = {"resize_max": 320, "match_threshold": 0.01}
    downloaded = ELoFTRMatcher(**options).match(*grey)
    original = ELoFTRMatcher(weights=str(CHECKPOINT), **options).match(*grey)
    assert len(downloaded) > 20
    np.testing.assert_array_equal(downloaded.kpts1, original.kpts1)


def test_download_resumes_after_the_connection_breaks(server, eloftr_file):
    server.files[hub_path("eloftr")] = eloftr_file
    server.cut_once.add(hub_path("eloftr"))
    path = hub.download("eloftr")
    assert hashlib.sha256(path.read_bytes()).hexdigest() == hashlib.sha256(eloftr_file).hexdigest()
    ranges = [rng for method, _, rng in server.log if method == "GET" and rng]
    assert ranges, "the second request should ask for the rest only"
    assert int(ranges[0].removeprefix("bytes=").split("-")[0]) >= len(eloftr_file) // 4


def test_corrupt_download_is_refused_and_removed(server, eloftr_file):
    corrupt = bytearray(eloftr_file)
    corrupt[len(corrupt) // 2 : len(corrupt) // 2 + 64] = bytes(64)
    server.files[hub_path("eloftr")] = bytes(corrupt)
    server.advertised[hub_path("eloftr")] = hashlib.sha256(eloftr_file).hexdigest()
    with pytest.raises(WeightsError, match="refused the download of eloftr .* sha256"):
        hub.download("eloftr")
    assert hub.status(get_source("eloftr")).state == "missing"
    assert not (hub.cache_folder() / hub.STAGING / "eloftr").exists()
    assert "matchanything_eloftr.safetensors" not in hub.read_manifest()


def test_download_of_another_models_file_is_refused_and_removed(server, eloftr_file):
    server.files[hub_path("roma")] = eloftr_file  # ELoFTR weights where ROMA's should be
    with pytest.raises(WeightsError, match="refused the download of roma .* does not fit"):
        hub.download("roma")
    assert not list(hub.cache_folder().glob("matchanything_roma*"))


def test_download_offline_names_the_manual_route(server, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(WeightsError) as error:
        hub.download("eloftr")
    message = str(error.value)
    assert "offline" in message and "vismatch/matchanything-eloftr" in message
    assert str(hub.cache_folder() / "matchanything_eloftr.safetensors") in message
    assert not server.log  # nothing was asked of the server


def test_download_without_a_connection_names_the_manual_route(server, monkeypatch):
    with socket.socket() as unused:
        unused.bind(("127.0.0.1", 0))
        port = unused.getsockname()[1]
    monkeypatch.setenv("HF_ENDPOINT", f"http://127.0.0.1:{port}")  # nothing listens there
    with pytest.raises(WeightsError, match="cannot reach .* Offline: download .* put it at"):
        hub.download("eloftr")


def small_dinov2() -> bytes:
    data = torch.load(REFERENCE / "roma_dinov2_small.pt", weights_only=True)
    buffer = io.BytesIO()
    torch.save({k.removeprefix("weights."): v for k, v in data.items() if "weights." in k}, buffer)
    return buffer.getvalue()


@pytest.fixture
def dinov2_source(server, monkeypatch):
    """The DINOv2 entry pointed at the local server, checked against the small test ViT."""
    if not (REFERENCE / "roma_dinov2_small.pt").exists():
        pytest.skip("reference fixtures absent")
    from matchers.roma.matcher import check_dinov2

    entry = dataclasses.replace(
        get_source("dinov2"),
        url=f"{server.url}/dinov2/dinov2_vitl14_pretrain.pth",
        check=lambda path: check_dinov2(path, REDUCED_VIT),
    )
    monkeypatch.setattr(hub, "get_source", lambda name: entry)
    return entry


def test_plain_url_download_resumes_an_earlier_part_and_is_verified(server, dinov2_source):
    body = small_dinov2()
    server.files["/dinov2/dinov2_vitl14_pretrain.pth"] = body
    staging = hub.cache_folder() / hub.STAGING / "dinov2"
    staging.mkdir(parents=True)
    (staging / "dinov2_vitl14_pretrain.pth.part").write_bytes(body[:3_000_000])  # cut off
    path = hub.download("dinov2")
    assert path.read_bytes() == body and path.name == "dinov2_vitl14_pretrain.pth"
    assert [rng for method, _, rng in server.log if method == "GET"] == ["bytes=3000000-"]
    assert hub.verify(dinov2_source).startswith("ok (sha256 matches")


def test_truncated_plain_url_download_is_refused_and_removed(server, dinov2_source):
    server.files["/dinov2/dinov2_vitl14_pretrain.pth"] = small_dinov2()[:100_000]
    with pytest.raises(WeightsError, match="refused the download of dinov2 .* truncated"):
        hub.download("dinov2")
    assert not (hub.cache_folder() / "dinov2_vitl14_pretrain.pth").exists()
    assert not (hub.cache_folder() / hub.STAGING / "dinov2").exists()


def test_verify_finds_a_changed_file_and_records_one_placed_by_hand(server, eloftr_file):
    server.files[hub_path("eloftr")] = eloftr_file
    path = hub.download("eloftr")
    entry = get_source("eloftr")
    assert hub.verify(entry).startswith("ok")
    with path.open("r+b") as handle:
        handle.seek(len(eloftr_file) // 2)
        handle.write(b"\0" * 16)
    assert hub.verify(entry).startswith("CHANGED")
    path.write_bytes(eloftr_file)  # put back by hand: unrecorded, so it is loaded
    assert hub.status(entry).state == "unverified"
    assert hub.verify(entry) == "ok (loads strictly; sha256 recorded)"
    assert hub.status(entry).state == "installed"


def test_weights_cli_download_list_status_verify(server, eloftr_file, capsys):
    server.files[hub_path("eloftr")] = eloftr_file
    assert main(["weights", "download", "eloftr"]) == 0
    assert "eloftr: installed" in capsys.readouterr().out
    assert main(["weights", "list"]) == 0
    listing = capsys.readouterr().out
    assert "huggingface.co/vismatch/matchanything-eloftr (model.safetensors)" in listing
    assert "installed" in listing and "missing" in listing and "MB" in listing
    assert main(["weights", "status"]) == 0
    status = capsys.readouterr().out
    assert "matchanything-eloftr: matchanything_eloftr.ckpt: installed" in status
    assert "dinov2_vitl14_pretrain.pth: missing (download `dinov2`)" in status
    assert main(["weights", "verify"]) == 0
    assert "eloftr (matchanything_eloftr.safetensors): ok" in capsys.readouterr().out


def test_weights_cli_download_failure_is_a_message(server, capsys):
    assert main(["weights", "download", "eloftr"]) == 2  # the server does not hold it
    assert "error:" in capsys.readouterr().err


def test_app_helpers_report_and_download_what_a_matcher_lacks(server, eloftr_file):
    server.files[hub_path("eloftr")] = eloftr_file
    assert "missing" in hub.weight_status("matchanything-eloftr")
    assert hub.weight_status("sift") == ""
    assert [p.name for p in hub.download_matcher("matchanything-eloftr")] == [
        "matchanything_eloftr.safetensors"
    ]
    assert hub.download_matcher("matchanything-eloftr") == []
    assert "installed" in hub.weight_status("matchanything-eloftr")


def test_download_button_in_the_match_tab(server, eloftr_file, page):
    """The missing matcher is greyed out in the dropdown; choosing it shows the Download
    button; a click fetches, verifies and installs its weights, and the page says so."""
    server.files[hub_path("eloftr")] = eloftr_file
    assert not page.locator("#download_weights").is_visible()  # the default needs nothing
    page.locator("#matcher input").first.click()
    missing = page.get_by_role("option", name="weights missing").first
    assert "MatchAnything-ELoFTR" in missing.inner_text()
    assert missing.evaluate("e => getComputedStyle(e).opacity") == "0.5"
    missing.click()
    page.locator("#download_weights").wait_for(state="visible")
    page.locator("#download_weights").click()
    page.get_by_text("matchanything-eloftr is ready").wait_for(timeout=60_000)
    page.locator("#download_weights").wait_for(state="hidden")
    assert "weights missing" not in page.locator("#matcher input").first.input_value()
    assert REGISTRY["matchanything-eloftr"].missing_weights() is None


def test_download_button_offline_names_the_manual_route(server, monkeypatch):
    from app.match_handlers import download_weights

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    status, choices, note, button = download_weights(
        "matchanything-eloftr", progress=lambda *args, **kwargs: None
    )
    assert status.startswith("**Error:** offline") and "put it at" in status
    assert button.visible and "⚠" in note
    assert ("MatchAnything-ELoFTR (semi-dense, weights missing)", "matchanything-eloftr") in [
        tuple(choice) for choice in choices.choices
    ]
