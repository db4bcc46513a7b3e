"""rerun's bundled web viewer serving one recording, bound to this machine.

The ``rerun`` command serves the viewer page and the recording (gRPC proxy) on two
ports; analytics are disabled in a private config folder, so nothing of the user's is
touched. The viewer page itself asks for web fonts and a version check, which fail
harmlessly offline.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

from .server import free_port


class RerunWebViewer:
    """``url`` shows ``recording``; ``close`` ends the servers."""

    def __init__(self, recording: Path, host: str = "127.0.0.1", timeout: float = 30.0):
        self.config = tempfile.TemporaryDirectory(prefix="matchanything-rerun-")
        env = {**os.environ, "XDG_CONFIG_HOME": self.config.name}
        command = [sys.executable, "-m", "rerun"]
        subprocess.run(
            [*command, "analytics", "disable"], env=env, capture_output=True, check=False
        )
        self.host = "127.0.0.1" if host == "0.0.0.0" else host
        self.web_port, self.grpc_port = free_port(host), free_port(host)
        self.process = subprocess.Popen(
            [
                *command,
                "--serve-web",
                "--bind",
                host,
                "--web-viewer-port",
                str(self.web_port),
                "--port",
                str(self.grpc_port),
                str(recording),
            ],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        self._wait(timeout)

    @property
    def url(self) -> str:
        source = f"rerun+http://{self.host}:{self.grpc_port}/proxy"
        return f"http://{self.host}:{self.web_port}/?url={urllib.parse.quote(source, safe='')}"

    def _wait(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError("the rerun viewer exited at start")
            try:
                urllib.request.urlopen(f"http://{self.host}:{self.web_port}/", timeout=1)
                return
            except OSError:
                time.sleep(0.3)
        self.close()
        raise RuntimeError(f"the rerun viewer did not start within {timeout:.0f} s")

    def close(self) -> None:
        """End the viewer and the binary it spawned (one process group)."""
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGTERM)
            self.process.wait(timeout=10)
        self.config.cleanup()
