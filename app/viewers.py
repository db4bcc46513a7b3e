"""The viewers the app serves beside itself, on this machine: the 3D view (a
reconstructed ``Scene`` in viser, frustums textured by their images, a GUI for the point
size and a reprojection-error filter) and rerun's bundled web viewer for a recording.

The ``rerun`` command serves its viewer's files and the recording (gRPC proxy) on two ports;
its analytics are disabled in a private config folder, so nothing of the user's is touched.
The browser gets the viewer from ``rerun_page``, which keeps it from contacting anything else.
"""

from __future__ import annotations

import atexit
import http.client
import importlib.util
import os
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from matchers.prepare import resize_longest_edge
from matchers.reconstruction import Scene, horizontal_fov_deg
from matchers.scene_export import scene_extent

from .children import Children
from .rerun_page import ViewerPage

TEXTURE_MAX_EDGE = 320  # frustum images are downscaled to this for the browser


def free_port(host: str = "127.0.0.1") -> int:
    """A port nobody listens on right now."""
    with socket.socket() as probe:
        probe.bind((host, 0))
        return probe.getsockname()[1]


class SceneViewer:
    """A viser server showing one scene; ``close`` ends it."""

    def __init__(
        self, scene: Scene, host: str = "127.0.0.1", port: int | None = None, max_error: float = 4.0
    ):
        import viser
        import viser.transforms as transforms

        self.scene = scene
        self.port = port or free_port(host)
        self.server = viser.ViserServer(host=host, port=self.port, verbose=False)
        self.server.scene.set_up_direction("-y")  # OpenCV cameras: y points down
        self.extent = scene_extent(scene)
        for index, camera in enumerate(scene.cameras):
            height, width = camera.image.shape[:2]
            fov_x = np.radians(horizontal_fov_deg(camera.K, width))
            fov_y = 2 * np.arctan(np.tan(fov_x / 2) * height / width)
            self.server.scene.add_camera_frustum(
                f"/cameras/{index:04d}",
                fov=float(fov_y),
                aspect=width / height,
                scale=0.04 * self.extent,
                image=resize_longest_edge(camera.image, TEXTURE_MAX_EDGE).image,
                wxyz=transforms.SO3.from_matrix(camera.R.T).wxyz,
                position=camera.centre,
                color=(230, 120, 20),
            )
        first = scene.cameras[0]
        look_at = np.median(scene.points, axis=0) if len(scene.points) else first.centre
        self.server.initial_camera.look_at = look_at
        self.server.initial_camera.position = (
            first.centre + first.R.T @ np.array([0.0, -0.6, -1.0]) * self.extent
        )
        self.server.initial_camera.up = first.R.T @ np.array([0.0, -1.0, 0.0])
        finite = scene.errors[np.isfinite(scene.errors)]
        largest = min(max(float(finite.max(initial=1.0)), 0.2), 20.0)  # a usable slider range
        self.point_size = self.server.gui.add_slider("Point size", 0.001, 0.03, 0.001, 0.004)
        self.max_error = self.server.gui.add_slider(
            "Max reprojection error (px)", 0.1, largest, 0.1, min(max_error, largest)
        )
        self.summary = self.server.gui.add_markdown("")
        self._cloud = None
        self.point_size.on_update(self.redraw)
        self.max_error.on_update(self.redraw)
        self.redraw()

    def redraw(self, _event=None) -> None:
        shown = self.scene.filtered(self.max_error.value)
        if self._cloud is not None:
            self._cloud.remove()
        self._cloud = self.server.scene.add_point_cloud(
            "/points",
            shown.points.astype(np.float32),
            shown.colors,
            point_size=self.point_size.value * self.extent,
            point_shape="circle",
            precision="float32",
        )
        self.summary.content = f"{len(shown.points)} of {len(self.scene.points)} points shown"

    def close(self) -> None:
        self.server.stop()


class RerunWebViewer:
    """``url`` shows ``recording`` offline; ``close`` ends the servers."""

    def __init__(
        self, recording: Path, children: Children, host: str = "127.0.0.1", timeout: float = 30.0
    ):
        # beside the recording, inside the app's scratch folder
        self.config = tempfile.TemporaryDirectory(prefix="rerun-config-", dir=recording.parent)
        env = {**os.environ, "XDG_CONFIG_HOME": self.config.name}
        command = [rerun_binary()]
        subprocess.run(
            [*command, "analytics", "disable"], env=env, capture_output=True, check=False
        )
        self.host = "127.0.0.1" if host == "0.0.0.0" else host
        self.web_port, self.grpc_port = free_port(host), free_port(host)
        self.process = children.start(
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
        )
        self.page: ViewerPage | None = None
        atexit.register(self.close)
        self._wait(timeout)
        self.page = ViewerPage(
            f"http://{self.host}:{self.web_port}",
            f"rerun+http://{self.host}:{self.grpc_port}/proxy",
            host,
        )

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.page.port}/"

    def _wait(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError("the rerun viewer exited at start")
            # http.client, not urllib: no proxy from the environment is ever asked
            probe = http.client.HTTPConnection(self.host, self.web_port, timeout=1)
            try:
                probe.request("GET", "/")
                probe.getresponse()
                return
            except OSError:
                time.sleep(0.3)
            finally:
                probe.close()
        self.close()
        raise RuntimeError(f"the rerun viewer did not start within {timeout:.0f} s")

    def close(self) -> None:
        """End the viewer (also at interpreter exit, and if this process dies)."""
        if self.page is not None:
            self.page.close()
            self.page = None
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
