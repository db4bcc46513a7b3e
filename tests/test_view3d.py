"""The viser 3D view: filtering logic, the page in Chromium, and the app's button."""

import re
import urllib.request

import numpy as np
import pytest
from gradio_client import Client, handle_file
from helpers import SCREENSHOTS, offline_page

from app.viewers import SceneViewer
from matchers.reconstruction import Camera, Scene, intrinsics_from_fov


def synthetic_scene() -> Scene:
    rng = np.random.default_rng(0)
    K = intrinsics_from_fov(64, 48, 60)
    image = (rng.random((48, 64, 3)) * 255).astype(np.uint8)
    cameras = tuple(
        Camera(K, np.eye(3), np.array([-0.5 * i, 0.0, 0.0]), image, f"c{i}") for i in range(3)
    )
    points = rng.uniform([-3, -2, 6], [3, 2, 12], (500, 3))
    colors = (rng.random((500, 3)) * 255).astype(np.uint8)
    return Scene(cameras, points, colors, np.linspace(0.0, 5.0, 500))


@pytest.fixture
def viewer():
    viewer = SceneViewer(synthetic_scene())
    yield viewer
    viewer.close()


def test_reprojection_filter_updates_the_points(viewer):
    assert viewer.summary.content == "400 of 500 points shown"  # default limit 4 px
    viewer.max_error.value = 1.0
    viewer.redraw()
    assert viewer.summary.content == "100 of 500 points shown"


@pytest.mark.browser
def test_viser_page_renders_offline(viewer):
    with offline_page(1280, 800) as (page, outside):
        page.goto(f"http://127.0.0.1:{viewer.port}/", wait_until="load")
        page.get_by_text("400 of 500 points shown").wait_for(timeout=30_000)
        assert page.locator("canvas").count() >= 1
        page.wait_for_timeout(2000)
        page.screenshot(path=str(SCREENSHOTS / "view3d.png"))
    assert outside == []


@pytest.mark.data
def test_app_opens_a_3d_view_of_a_kitti_pair(app_url, data_dir):
    frames = data_dir / "video/kitti_seq1/image_l"
    client = Client(app_url, verbose=False)
    client.predict(
        image0=handle_file(str(frames / "000000.png")),
        image1=handle_file(str(frames / "000003.png")),
        matcher="sift",
        resize_max=1600,
        model="fundamental",
        method="magsac",
        threshold=1.0,
        api_name="/match",
    )
    link = client.predict(60, api_name="/view3d")
    port = int(re.search(r"127\.0\.0\.1:(\d+)/", link)[1])
    assert "points" in link
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as response:
        assert response.status == 200


def test_app_explains_a_3d_view_without_matches(app_url):
    with pytest.raises(Exception, match="Match a pair first"):
        Client(app_url, verbose=False).predict(60, api_name="/view3d")
