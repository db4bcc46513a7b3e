"""The 3D view: a reconstructed ``Scene`` served by viser on this machine.

Frustums are textured by their images; the GUI sets the point size and a maximum
reprojection error that filters the points live.
"""

from __future__ import annotations

import numpy as np

from matchers.reconstruction import Scene, horizontal_fov_deg
from matchers.resize import resize_longest_edge
from matchers.scene_export import scene_extent

from .server import free_port

TEXTURE_MAX_EDGE = 320  # frustum images are downscaled to this for the browser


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
