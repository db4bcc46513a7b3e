"""Frames of a sequence: a video file, a folder of images or a zip of images."""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from matchers.imageio import ImageLoadError, load_image
from matchers.prepare import IMAGE_SUFFIXES

from .input_limits import (
    MAX_FRAME_PIXELS,
    MAX_VIDEO_FRAMES,
    InputLimitError,
    check_frame_size,
    check_kept,
    check_video_header,
    image_entries,
)


@dataclass(frozen=True, eq=False)
class Frames:
    """Subsampled frames of one sequence.

    Attributes:
        images: (H, W, 3) uint8 RGB per kept frame, all the same size.
        indices: original frame number of each kept frame.
        names: file name (or "frame_000123") of each kept frame.
    """

    images: tuple[np.ndarray, ...]
    indices: tuple[int, ...]
    names: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.images)


def _select(total: int, interval: int, max_frames: int | None) -> list[int]:
    chosen = list(range(0, total, max(interval, 1)))
    return chosen[:max_frames] if max_frames else chosen


def read_frames(source: str | Path, interval: int = 4, max_frames: int | None = None) -> Frames:
    """Every ``interval``-th frame (the paper subsamples by 4), at most ``max_frames``.

    Raises:
        InputLimitError: a zip or video beyond the limits of ``pretrain.input_limits``.
        ImageLoadError: unreadable input, fewer than two frames or frames of different sizes.
    """
    path = Path(source)
    if path.is_dir():
        if (path / "image_l").is_dir():  # KITTI layout
            path = path / "image_l"
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        chosen = _select(len(files), interval, max_frames)
        frames = [(i, files[i].name, load_image(files[i]).rgb) for i in chosen]
    elif zipfile.is_zipfile(path):
        frames = _read_zip(path, interval, max_frames)
    else:
        frames = _read_video(path, interval, max_frames)
    if len(frames) < 2:
        raise ImageLoadError(f"{path.name}: fewer than two frames to track (found {len(frames)}).")
    if len({image.shape for _, _, image in frames}) > 1:
        raise ImageLoadError(f"{path.name}: frames differ in size.")
    indices, names, images = zip(*frames, strict=True)
    return Frames(tuple(images), tuple(indices), tuple(names))


def _read_zip(path: Path, interval: int, max_frames: int | None):
    try:
        with zipfile.ZipFile(path) as archive:
            members = image_entries(archive, path.name, IMAGE_SUFFIXES)
            chosen = _select(len(members), interval, max_frames)
            frames = []
            for i in chosen:
                name = Path(members[i].filename).name
                data = archive.read(members[i])
                rgb = load_image(data, name=name, max_pixels=MAX_FRAME_PIXELS).rgb
                check_kept(len(chosen), rgb.nbytes, path.name)
                frames.append((i, name, rgb))
            return frames
    except (zipfile.BadZipFile, EOFError, NotImplementedError) as error:
        raise ImageLoadError(f"{path.name}: a damaged or unsupported zip ({error}).") from None


def _read_video(path: Path, interval: int, max_frames: int | None):
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise ImageLoadError(f"{path.name}: not a readable video, image folder or zip of images.")
    try:
        return _decode(capture, path.name, interval, max_frames)
    finally:
        capture.release()


def _decode(capture, label: str, interval: int, max_frames: int | None):
    """The kept frames, the header's claims checked first and the frames as they come."""
    claimed = capture.get(cv2.CAP_PROP_FRAME_COUNT)
    width = capture.get(cv2.CAP_PROP_FRAME_WIDTH)
    height = capture.get(cv2.CAP_PROP_FRAME_HEIGHT)
    check_video_header(claimed, width, height, label)
    if claimed > 0:  # the frames that will be kept, at the header's size
        check_kept(len(_select(int(claimed), interval, max_frames)), int(width * height * 3), label)
    frames, index = [], 0
    while True:
        ok, bgr = capture.read()
        if not ok:
            break
        if index >= MAX_VIDEO_FRAMES:
            raise InputLimitError(f"{label}: more than {MAX_VIDEO_FRAMES} frames.")
        if index % max(interval, 1) == 0:
            check_frame_size(bgr.shape[1], bgr.shape[0], label)
            frames.append((index, f"frame_{index:06d}", cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)))
            check_kept(len(frames), bgr.nbytes, label)
            if max_frames and len(frames) >= max_frames:
                break
        index += 1
    if not frames:  # the first frame is always kept
        raise ImageLoadError(f"{label}: the video holds no frames.")
    return frames
