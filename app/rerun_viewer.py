"""rerun's bundled web viewer serving one recording, bound to this machine.

The ``rerun`` command serves the viewer page and the recording (gRPC proxy) on two
ports; analytics are disabled in a private config folder, so nothing of the user's is
touched. The viewer page itself asks for web fonts and a version check, which fail
harmlessly offline.
"""

from __future__ import annotations

import atexit
import ctypes
import importlib.util
import os
import signal
import subprocess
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
        command = [rerun_binary()]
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
            preexec_fn=_die_with_parent,
        )
        atexit.register(self.close)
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
        """End the viewer (also at interpreter exit, and if this process dies)."""
        if self.process.poll() is None:
            self.process.terminate()
            self.process.wait(timeout=10)
        self.config.cleanup()
        atexit.unregister(self.close)


def rerun_binary() -> str:
    """The viewer binary shipped in the rerun-sdk wheel (not the Python wrapper, so that
    one process is all there is to stop)."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("rerun-sdk's viewer binary (rerun_cli) is not installed")
    return os.path.join(next(iter(spec.submodule_search_locations)), "rerun")


def _die_with_parent() -> None:
    """In the child before exec: get SIGTERM when the parent dies (Linux prctl)."""
    PR_SET_PDEATHSIG = 1
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass
