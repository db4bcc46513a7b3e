"""The page of rerun's web viewer, served by the app so that the browser contacts only
127.0.0.1 (or ``--host``).

rerun's own page (``rerun --serve-web``) loads the Inter font from Google Fonts, and its
viewer asks GitHub for the latest release, fetches an examples manifest from app.rerun.io
and posts usage events to tel.rerun.io; ``rerun analytics disable`` reaches only the native
viewer. This page starts rerun's bundled viewer (``re_viewer.js`` and its wasm, relayed from
rerun's server) itself:
- with the viewer's own switches off: ``check_for_updates_on_startup`` (the GitHub check),
  ``hide_welcome_screen`` (the examples manifest); ``persist`` and ``enable_history`` off
  too (nothing kept in the browser, the app page's history untouched);
- with system fonts (the viewer's interface draws with fonts built into its wasm);
- with a ``fetch`` that refuses other origins, as offline, before any request is made: the
  web viewer's telemetry has no switch;
- under a Content-Security-Policy that lets the browser contact only this page's server and
  the recording's: the guarantee, whatever a later viewer adds.
"""

from __future__ import annotations

import http.client
import json
import shutil
import threading
import urllib.parse
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

RELAYED = ("/re_viewer.js", "/re_viewer_bg.wasm", "/favicon.ico")  # rerun's server's files
OPTIONS = {  # the viewer's start options (rerun's ``WebHandle``) besides the recording
    "check_for_updates_on_startup": False,
    "hide_welcome_screen": True,
    "persist": False,
    "enable_history": False,
}

PAGE = """<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>Rerun viewer</title>
<style>
html, body { margin: 0; height: 100%; overflow: hidden; background: #0d1011; }
canvas { position: absolute; inset: 0; width: 100%; height: 100%; }
p { color: #cad8de; font: 14px system-ui, sans-serif; padding: 1em; }
</style>
</head>
<body>
<canvas id="viewer"></canvas>
<script src="re_viewer.js"></script>
<script src="start.js"></script>
</body>
</html>
"""

# Our start-up script; a file, not inline, so that the policy allows no inline script.
START = """"use strict";
const allowed = new Set([location.origin, ...%(origins)s]);
const fetchAllowed = window.fetch.bind(window);
window.fetch = (resource, init) => {
  const url = new URL(resource instanceof Request ? resource.url : String(resource), location.href);
  if (allowed.has(url.origin)) return fetchAllowed(resource, init);
  const note = url.href + " is not contacted: this viewer is offline";
  console.warn(note);
  return Promise.reject(new TypeError(note));
};
wasm_bindgen({ module_or_path: "re_viewer_bg.wasm" })
  .then(() => new wasm_bindgen.WebHandle(%(options)s).start(document.getElementById("viewer")))
  .catch((error) => {
    const message = document.createElement("p");
    message.textContent = "The rerun viewer failed to start: " + error;
    document.body.replaceChildren(message);
  });
"""


def content_security_policy(origins: list[str]) -> str:
    """Only this page's server, and ``origins`` for the viewer's connections."""
    connect = " ".join(["'self'", *origins])
    return (
        "default-src 'none'; script-src 'self' 'wasm-unsafe-eval'; "
        f"connect-src {connect}; style-src 'self' 'unsafe-inline'; "
        "img-src 'self' data: blob:; font-src 'self' data:; media-src 'self' blob:; "
        "worker-src 'self' blob:; base-uri 'none'; form-action 'none'"
    )


class ViewerPage:
    """Serves on ``host`` (a free port) the viewer page for ``recording``, a
    ``rerun+http://`` address, with rerun's files from ``files`` (its web viewer server);
    ``close`` ends it."""

    def __init__(self, files: str, recording: str, host: str):
        source = urllib.parse.urlsplit(files)
        origins = ["http://" + urllib.parse.urlsplit(recording).netloc]  # the gRPC proxy
        policy = content_security_policy(origins)
        script = START % {
            "origins": json.dumps(origins),
            "options": json.dumps({**OPTIONS, "url": recording}),
        }

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self):
                path = self.path.split("?", 1)[0]
                if path == "/":
                    self._send(PAGE.encode(), "text/html; charset=utf-8")
                elif path == "/start.js":
                    self._send(script.encode(), "text/javascript; charset=utf-8")
                elif path in RELAYED:
                    self._relay(path)
                else:
                    self.send_error(404)

            def _send(self, body: bytes, kind: str) -> None:
                self.send_response(200)
                self._headers(kind, len(body))
                self.wfile.write(body)

            def _relay(self, path: str) -> None:
                # http.client, not urllib: no proxy from the environment is ever asked
                connection = http.client.HTTPConnection(source.hostname, source.port, timeout=30)
                try:
                    connection.request("GET", path)
                    response = connection.getresponse()
                    if response.status != 200:
                        self.send_error(response.status)
                        return
                    self.send_response(200)
                    self._headers(response.getheader("Content-Type"), None)
                    shutil.copyfileobj(response, self.wfile, 1 << 20)
                except OSError:
                    self.close_connection = True  # rerun's server ended, or the browser left
                finally:
                    connection.close()

            def _headers(self, kind: str | None, length: int | None) -> None:
                self.send_header("Content-Type", kind or "application/octet-stream")
                if length is not None:
                    self.send_header("Content-Length", str(length))
                self.send_header("Content-Security-Policy", policy)
                self.end_headers()

            def log_message(self, *args) -> None:
                pass  # quiet, like the app's other viewers

        self.server = ThreadingHTTPServer((host, 0), Handler)
        self.server.daemon_threads = True
        self.port = self.server.server_address[1]
        self._thread = threading.Thread(
            target=self.server.serve_forever, name="rerun-page", daemon=True
        )
        self._thread.start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()
        self._thread.join(timeout=5)
