"""Hostile sequence inputs (zips and videos) are refused with a message naming the limit,
before they cost memory or disk, and nothing is written outside the caller's folder."""

import io
import stat
import zipfile

import cv2
import numpy as np
import pytest
from PIL import Image

from app.cli import main
from pretrain import input_limits
from pretrain.input_limits import InputLimitError
from pretrain.video import read_frames


def png_bytes(seed=0):
    buffer = io.BytesIO()
    pixels = np.random.default_rng(seed).integers(0, 255, (24, 32, 3), np.uint8)
    Image.fromarray(pixels).save(buffer, format="PNG")
    return buffer.getvalue()


def zip_with(path, entries):
    """``entries``: (ZipInfo or name, bytes) written as given (no name clean-up)."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        for info, data in entries:
            archive.writestr(info, data)
    return path


def frames(count=3):
    return [(f"{i:03d}.png", png_bytes(i)) for i in range(count)]


@pytest.mark.parametrize("name", ["../evil.png", "a/../../evil.png", "/tmp/evil.png", "C:evil.png"])
def test_entries_outside_the_archive_are_refused(tmp_path, name):
    upload = zip_with(tmp_path / "x.zip", [*frames(), (name, png_bytes(9))])
    with pytest.raises(InputLimitError, match="points outside the archive"):
        read_frames(upload, interval=1)
    assert not list(tmp_path.parent.glob("evil.png")) and not (tmp_path / "evil.png").exists()


def test_a_symlink_entry_is_refused(tmp_path):
    link = zipfile.ZipInfo("001.png")
    link.external_attr = (stat.S_IFLNK | 0o777) << 16
    upload = zip_with(tmp_path / "x.zip", [("000.png", png_bytes()), (link, "/etc/passwd")])
    with pytest.raises(InputLimitError, match="is a link"):
        read_frames(upload, interval=1)


def test_a_zip_bomb_is_refused_before_it_expands(tmp_path):
    upload = zip_with(tmp_path / "bomb.zip", [*frames(), ("big.png", bytes(20 * 1024**2))])
    assert upload.stat().st_size < 100_000  # 20 MiB of zeros deflate ~1000:1
    with pytest.raises(InputLimitError, match="expands more than 100 times"):
        read_frames(upload, interval=1)


def test_a_zip_expanding_beyond_the_total_is_refused(tmp_path, monkeypatch):
    # The real total (2 GiB) is lowered so that incompressible entries reach it quickly.
    monkeypatch.setattr(input_limits, "MAX_ARCHIVE_BYTES", 2 * 1024**2)
    noise = np.random.default_rng(0).bytes(1024**2)
    upload = zip_with(tmp_path / "x.zip", [(f"{i}.png", noise) for i in range(3)])
    with pytest.raises(InputLimitError, match="expands to"):
        read_frames(upload, interval=1)


def test_thousands_of_tiny_entries_are_refused(tmp_path):
    count = input_limits.MAX_ARCHIVE_ENTRIES + 1
    upload = zip_with(tmp_path / "x.zip", [(f"{i:05d}.png", b"x") for i in range(count)])
    with pytest.raises(InputLimitError, match=f"{count} entries"):
        read_frames(upload, interval=1)


def test_a_safe_zip_still_reads(tmp_path):
    upload = zip_with(tmp_path / "x.zip", [(f"seq/{n}", data) for n, data in frames()])
    assert read_frames(upload, interval=1).names == ("000.png", "001.png", "002.png")


def write_video(path, count, size=(64, 48)):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, size)
    for i in range(count):
        writer.write(np.full((size[1], size[0], 3), 20 * i, np.uint8))
    writer.release()
    return path


def test_a_video_without_frames_is_refused(tmp_path):
    with pytest.raises(ValueError, match="holds no frames"):
        read_frames(write_video(tmp_path / "empty.avi", 0))


class ClaimingCapture:
    """A real ``cv2.VideoCapture`` whose header properties say what ``claims`` says."""

    claims: dict = {}

    def __init__(self, path):
        self.capture = REAL_CAPTURE(path)

    def get(self, prop):
        return self.claims.get(prop, self.capture.get(prop))

    def __getattr__(self, name):
        return getattr(self.capture, name)


REAL_CAPTURE = cv2.VideoCapture


@pytest.mark.parametrize(
    ("claims", "message"),
    [
        ({cv2.CAP_PROP_FRAME_COUNT: 1e6}, "claims 1000000 frames"),
        ({cv2.CAP_PROP_FRAME_WIDTH: 20000, cv2.CAP_PROP_FRAME_HEIGHT: 20000}, "20000x20000"),
        (
            {
                cv2.CAP_PROP_FRAME_COUNT: 50_000,
                cv2.CAP_PROP_FRAME_WIDTH: 3840,
                cv2.CAP_PROP_FRAME_HEIGHT: 2160,
            },
            "exceed the 4 GiB",
        ),
    ],
)
def test_a_video_claiming_too_much_is_refused_before_decoding(
    tmp_path, monkeypatch, claims, message
):
    # The header's claims are patched in the reader's property query: a real file claiming
    # 10^6 frames or 20000x20000 pixels would take crafting each container's header.
    video = write_video(tmp_path / "clip.avi", 3)
    monkeypatch.setattr(ClaimingCapture, "claims", claims)
    monkeypatch.setattr(cv2, "VideoCapture", ClaimingCapture)
    with pytest.raises(InputLimitError, match=message):
        read_frames(video, interval=1)


def test_the_cli_refuses_with_a_message(tmp_path, capsys):
    upload = zip_with(tmp_path / "x.zip", [*frames(), ("../evil.png", png_bytes())])
    assert main(["tracks", str(upload), "--out", str(tmp_path / "out"), "--matcher", "sift"]) == 2
    assert "points outside the archive" in capsys.readouterr().err
    assert not (tmp_path / "evil.png").exists()
