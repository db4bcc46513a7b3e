"""Wrong or hostile requests through gradio_client: each gets an error message, and the
next valid request is served."""

import os
import tempfile
import zipfile
from pathlib import Path

import cv2
import pytest
from gradio_client import Client, handle_file
from helpers import write_pair
from test_app_tracks import run_tracks, zip_of
from test_input_limits import ClaimingCapture, write_video
from test_tracks import synthetic_video

from app.lifecycle import OWNER_FILE, SCRATCH_PREFIX
from pretrain.input_limits import MAX_ARCHIVE_ENTRIES


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    return write_pair(tmp_path_factory.mktemp("pair"))[:2]


@pytest.fixture(scope="module")
def client(app_url):
    return Client(app_url, verbose=False)


def valid(pair):
    files = {"image0": handle_file(str(pair[0])), "image1": handle_file(str(pair[1]))}
    return {**files, "matcher": "sift", "prealign": "none"}  # "none": quick


BAD_MATCH = {
    "no image 1": ({"image1": None}, "Upload image 1 first"),
    "a number for an image": ({"image0": 5}, "FileData"),
    "a path string for an image": ({"image0": "/etc/passwd"}, "FileData"),
    "an unknown matcher": ({"matcher": "nope"}, "not in the list of choices"),
    "a number for the matcher": ({"matcher": 3}, "not in the list of choices"),
    "text for the resolution": ({"resize_max": "abc"}, "preprocess input component"),
    "a list for the threshold": ({"threshold": [1, 2]}, "preprocess input component"),
    "negative max matches": ({"max_matches": -5}, "less than minimum"),
    "an unknown model": ({"model": "banana"}, "not in the list of choices"),
    "an unknown pre-alignment": ({"prealign": "sideways"}, "not in the list of choices"),
    "an opacity out of range": ({"alpha": 1e9}, "greater than maximum"),
    "a zero tile": ({"tile": 0}, "less than minimum"),
    "text for non-rigid": ({"nonrigid": "false"}, "nonrigid must be true or false"),
}


@pytest.mark.parametrize("case", BAD_MATCH, ids=list(BAD_MATCH))
def test_a_wrong_match_request_is_a_message_and_the_next_is_served(client, pair, case):
    change, message = BAD_MATCH[case]
    with pytest.raises(Exception, match=message):  # noqa: B017 - gradio_client's AppError
        client.predict(**{**valid(pair), **change}, api_name="/match")
    *_, transform, _ = client.predict(**valid(pair), api_name="/match")
    assert transform["success"]


def test_a_missing_argument_is_refused_by_the_client(client, pair):
    with pytest.raises(TypeError, match="image1"):
        client.predict(image0=handle_file(str(pair[0])), api_name="/match")


def hostile_zips(folder):
    frames = sorted(folder.glob("*.png"))
    outside = zip_of(folder, folder / "outside.zip")
    with zipfile.ZipFile(outside, "a") as archive:
        archive.writestr(zipfile.ZipInfo("../../evil.png"), frames[0].read_bytes())
    bomb = zip_of(folder, folder / "bomb.zip")
    with zipfile.ZipFile(bomb, "a", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("huge.png", bytes(20 * 1024**2))
    many = folder / "many.zip"
    with zipfile.ZipFile(many, "w") as archive:
        for i in range(MAX_ARCHIVE_ENTRIES + 1):
            archive.writestr(f"{i:05d}.png", b"x")
    return {
        outside: "points outside the archive",
        bomb: "expands more than",
        many: "entries in the zip",
    }


def scratch_folders() -> set[Path]:
    """Every folder in the scratch of the apps this process serves."""
    roots = Path(tempfile.gettempdir()).glob(f"{SCRATCH_PREFIX}*")
    ours = [r for r in roots if (r / OWNER_FILE).read_text() == str(os.getpid())]
    return {p for root in ours for p in root.rglob("*") if p.is_dir()}


def test_hostile_tracks_uploads_are_refused_and_the_next_run_is_served(client, tmp_path):
    synthetic_video(tmp_path, count=4)
    before = scratch_folders()
    assert before  # the app's exports folder at least
    for upload, message in hostile_zips(tmp_path).items():
        with pytest.raises(Exception, match=message):  # noqa: B017 - gradio_client's AppError
            run_tracks(client, upload)
    assert not (tmp_path.parent / "evil.png").exists()
    runs = {p for p in scratch_folders() - before if "gradio" not in p.parts}
    assert not runs  # a refused run's folder is removed (uploads stay in Gradio's cache)
    summary, stats, *_ = run_tracks(client, zip_of(tmp_path, tmp_path / "ok.zip"), min_covisible=10)
    assert stats["frames"] == 4 and "tracks" in summary


@pytest.mark.parametrize(
    ("frames", "claims", "message"),
    [(0, {}, "holds no frames"), (3, {cv2.CAP_PROP_FRAME_COUNT: 1e6}, "claims 1000000 frames")],
    ids=["no frames", "a million frames claimed"],
)
def test_a_hostile_video_is_refused_through_the_app(
    client, tmp_path, monkeypatch, frames, claims, message
):
    # The app runs in this process, so the patched header query is the server's.
    monkeypatch.setattr(ClaimingCapture, "claims", claims)
    monkeypatch.setattr(cv2, "VideoCapture", ClaimingCapture)
    with pytest.raises(Exception, match=message):  # noqa: B017 - gradio_client's AppError
        run_tracks(client, write_video(tmp_path / "clip.avi", frames))
