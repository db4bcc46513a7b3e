"""Serving options: login, upload size and pixel limits."""

import pytest
from gradio_client import Client, handle_file
from helpers import write_pair
from PIL import Image

from app.server import launch, parse_auth
from app.viewers import free_port


def test_parse_auth():
    assert parse_auth("ann:s3cret:x") == ("ann", "s3cret:x")
    assert parse_auth(None) is None
    with pytest.raises(ValueError, match="USER:PASSWORD"):
        parse_auth("nopassword")


@pytest.fixture(scope="module")
def guarded_url():
    demo = launch(
        port=free_port(), auth="ann:s3cret", max_upload_mb=1, max_pixels=200_000, block=False
    )
    yield demo.local_url
    demo.close()


def arguments(path0, path1):
    return {"image0": handle_file(str(path0)), "image1": handle_file(str(path1)), "matcher": "sift"}


def test_login_is_required(guarded_url):
    with pytest.raises(Exception):  # noqa: B017 - gradio_client raises several types here
        Client(guarded_url, verbose=False)
    Client(guarded_url, auth=("ann", "s3cret"), verbose=False)


def test_too_many_pixels_and_too_large_uploads_are_refused(guarded_url, tmp_path):
    client = Client(guarded_url, auth=("ann", "s3cret"), verbose=False)
    small0, small1, _ = write_pair(tmp_path, 400, 300)
    big0, big1, _ = write_pair(tmp_path, 640, 480, seed=9)  # 307 200 px > 200 000
    with pytest.raises(Exception, match="megapixels"):
        client.predict(**arguments(big0, big1), api_name="/match")
    huge = tmp_path / "huge.png"
    Image.effect_noise((1200, 1200), 80).convert("RGB").save(huge)  # > 1 MB of noise
    assert huge.stat().st_size > 1_000_000
    with pytest.raises(Exception):  # noqa: B017 - refused by the upload limit
        client.predict(**arguments(huge, small1), api_name="/match")
    *_, transform, _ = client.predict(**arguments(small0, small1), api_name="/match")
    assert transform["success"]
