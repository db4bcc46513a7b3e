"""Tier 4: the app at 1280x720 in Chromium contacts nothing outside 127.0.0.1 — on every
tab, the rerun viewer embedded in the Tracks tab included. Every request the browser makes
(the page, its frames, their workers, websockets) is recorded.

Outside requests are stopped by Chromium itself (no name resolves but the loopback's, and
everything else goes to a dead proxy), not by ``page.route``: Playwright's interception
holds back the streamed reply that carries a small recording to the rerun viewer."""

import contextlib
from urllib.parse import urlsplit

import pytest
from helpers import CHROMIUM
from test_app_tracks import zip_of
from test_tracks import synthetic_video

pytestmark = pytest.mark.browser

LOCAL_HOSTS = {"127.0.0.1", "localhost"}
FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1, EXCLUDE localhost",
    "--proxy-server=http://127.0.0.1:9",  # the loopback bypasses it, all else fails there
]
TABS = {"Match", "Annotate", "Evaluate", "Tracks"}
REFUSED = "is not contacted"  # the viewer page's note for a fetch it refuses (rerun_page.py)
CSP = "Content Security Policy"  # Chromium's note for a request the page's policy blocked


def is_outside(url: str) -> bool:
    parts = urlsplit(url)
    return parts.scheme not in ("data", "blob", "about") and parts.hostname not in LOCAL_HOSTS


class Log:
    """What the browser asked for (``requests``) and said (``console``)."""

    def __init__(self):
        self.requests: list[str] = []
        self.console: list[str] = []

    def outside(self) -> list[str]:
        return [url for url in self.requests if is_outside(url)]

    def notes(self, text: str) -> list[str]:
        return [line for line in self.console if text in line]


@contextlib.contextmanager
def recorded_page(width: int = 1280, height: int = 720):
    """(page, log): headless Chromium recording every request of its context."""
    from playwright.sync_api import sync_playwright

    if not CHROMIUM.exists():
        pytest.skip("Debian's chromium is not installed (apt-get install chromium)")
    log = Log()
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=FLAGS)
        context = browser.new_context(viewport={"width": width, "height": height})
        context.on("request", lambda request: log.requests.append(request.url))  # all frames
        page = context.new_page()
        page.on("websocket", lambda socket: log.requests.append(socket.url))
        page.on("worker", lambda worker: log.requests.append(worker.url))
        page.on("console", lambda message: log.console.append(message.text))
        try:
            yield page, log
        finally:
            browser.close()


def build_tracks(page, tmp_path) -> None:
    """Run a small SIFT tracks job in the Tracks tab; returns once its rerun viewer has
    started (the wasm loaded) and asked for the recording."""
    synthetic_video(tmp_path)
    upload = zip_of(tmp_path, tmp_path / "frames.zip")
    page.locator("#tracks_file input[type=file]").set_input_files(str(upload))
    page.locator("#tracks_file").get_by_text("frames.zip").first.wait_for()
    page.get_by_role("combobox", name="Matcher").filter(visible=True).click()
    page.get_by_role("option", name="SIFT (sparse)", exact=True).click()
    for label, value in (
        ("Match with the next K frames", "3"),
        ("Pairs: frames apart, more than", "2"),
        ("Pairs: co-visible tracks", "30"),
        ("Pairs: mean motion (px)", "10"),
    ):
        page.get_by_label(label).fill(value)
    with page.expect_request(lambda r: "MessageProxyService" in r.url, timeout=60_000):
        page.locator("#tracks_run").click()  # the run, the viewer's page, its recording


def test_no_request_leaves_the_loopback_on_any_tab(app_url, tmp_path):
    with recorded_page() as (page, log):
        page.goto(app_url, wait_until="load")
        page.locator("#match").wait_for()
        tabs = set(page.get_by_role("tab").all_inner_texts())
        assert TABS <= tabs
        for name in sorted(tabs - {"Tracks"}) + ["Tracks"]:
            page.get_by_role("tab", name=name, exact=True).click()
            page.wait_for_timeout(500)
        build_tracks(page, tmp_path)
        page.wait_for_timeout(5000)  # it draws the recording; its start-up calls are done
        viewer_page = page.locator("#tracks_viewer iframe").get_attribute("src")

    assert any(url.startswith(viewer_page) for url in log.requests)  # the viewer was seen
    assert any(url.endswith("/re_viewer_bg.wasm") for url in log.requests)
    assert log.outside() == [], f"requests outside 127.0.0.1: {log.outside()}"
    assert log.notes(CSP) == [], "the page's policy had to block a request"
    # the viewer's only attempt is its telemetry (no switch), refused in the page
    refused = {line.split(REFUSED)[0].split()[-1] for line in log.notes(REFUSED)}
    assert refused <= {"https://tel.rerun.io/api/pog"}, refused
