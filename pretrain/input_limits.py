"""What a sequence's input (a zip of frames or a video) may be: every limit in one place,
checked before the input costs memory, disk or time, and refused with a message that names
the limit. Nothing is extracted to disk; zip entries are read into memory one at a time."""

from __future__ import annotations

import re
import stat
import zipfile
from pathlib import PurePosixPath

from matchers.imageio import ImageLoadError

MAX_ARCHIVE_ENTRIES = 5_000  # entries in a zip of frames (KITTI's longest sequence: 4 661)
MAX_ARCHIVE_BYTES = 2 * 1024**3  # total uncompressed size of a zip's entries
MAX_COMPRESSION_RATIO = 100  # uncompressed / compressed size of one entry (frames barely shrink)
RATIO_FREE_BYTES = 1024**2  # entries up to this size are not held to the ratio
MAX_VIDEO_FRAMES = 100_000  # frames a video may hold (an hour at 25 fps is 90 000)
MAX_FRAME_PIXELS = 4096 * 4096  # pixels of one frame (4K video is 3840x2160)
MAX_KEPT_BYTES = 4 * 1024**3  # the kept frames, decoded, held in memory together


class InputLimitError(ImageLoadError):
    """A sequence refused as unsafe or beyond a limit; the message says which."""


def image_entries(archive: zipfile.ZipFile, label: str, suffixes) -> list[zipfile.ZipInfo]:
    """The image entries of ``archive``, sorted by name, once the whole archive passed: no
    entry outside it (absolute, ``..``) or a link, at most ``MAX_ARCHIVE_ENTRIES`` entries,
    ``MAX_ARCHIVE_BYTES`` in all and no entry expanding more than ``MAX_COMPRESSION_RATIO``
    times (a zip bomb)."""
    entries = archive.infolist()
    if len(entries) > MAX_ARCHIVE_ENTRIES:
        raise InputLimitError(
            f"{label}: {len(entries)} entries in the zip; at most {MAX_ARCHIVE_ENTRIES} are read."
        )
    total = 0
    for entry in entries:
        parts = PurePosixPath(entry.filename.replace("\\", "/")).parts
        absolute = entry.filename.startswith(("/", "\\")) or re.match(r"[A-Za-z]:", entry.filename)
        if absolute or ".." in parts:
            raise InputLimitError(
                f"{label}: the zip entry {entry.filename!r} points outside the archive."
            )
        if stat.S_ISLNK(entry.external_attr >> 16):
            raise InputLimitError(f"{label}: the zip entry {entry.filename!r} is a link.")
        ratio_limit = MAX_COMPRESSION_RATIO * max(entry.compress_size, 1)
        if entry.file_size > max(RATIO_FREE_BYTES, ratio_limit):
            raise InputLimitError(
                f"{label}: the zip entry {entry.filename!r} expands more than "
                f"{MAX_COMPRESSION_RATIO} times (a zip bomb?)."
            )
        total += entry.file_size
    if total > MAX_ARCHIVE_BYTES:
        raise InputLimitError(
            f"{label}: the zip expands to {total / 1024**3:.1f} GiB; at most "
            f"{MAX_ARCHIVE_BYTES / 1024**3:.0f} GiB are read."
        )
    return sorted(
        (
            e
            for e in entries
            if not e.is_dir()
            and PurePosixPath(e.filename).suffix.lower() in suffixes
            and not e.filename.startswith("__MACOSX")
        ),
        key=lambda e: e.filename,
    )


def check_video_header(frames: float, width: float, height: float, label: str) -> None:
    """Refuse a video whose header claims more than ``MAX_VIDEO_FRAMES`` frames or frames
    of more than ``MAX_FRAME_PIXELS`` pixels (0 or less: not stated, checked while reading)."""
    if frames > MAX_VIDEO_FRAMES:
        raise InputLimitError(
            f"{label}: the video claims {frames:.0f} frames; at most {MAX_VIDEO_FRAMES} are read."
        )
    check_frame_size(width, height, label)


def check_frame_size(width: float, height: float, label: str) -> None:
    if width * height > MAX_FRAME_PIXELS:
        raise InputLimitError(
            f"{label}: frames of {width:.0f}x{height:.0f} pixels; at most "
            f"{MAX_FRAME_PIXELS / 1e6:.1f} megapixels per frame."
        )


def check_kept(count: int, frame_bytes: int, label: str) -> None:
    """Refuse keeping ``count`` decoded frames of ``frame_bytes`` each beyond ``MAX_KEPT_BYTES``."""
    if count * frame_bytes > MAX_KEPT_BYTES:
        raise InputLimitError(
            f"{label}: {count} frames of {frame_bytes / 1024**2:.0f} MiB exceed the "
            f"{MAX_KEPT_BYTES / 1024**3:.0f} GiB held at once; keep fewer frames "
            "(frame interval, maximum frames)."
        )
