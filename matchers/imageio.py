"""Image input: decode what users actually hold, refuse the rest with a clear message.

``load_image`` keeps the decoded pixels (any dtype, orientation applied) and derives
one display/matching version: (H, W, 3) uint8 RGB, contrast-stretched between
percentiles when the input has more than 8 bits (thermal, SAR, 16-bit microscopy).
"""

from __future__ import annotations

import hashlib
import io
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

DEFAULT_MAX_PIXELS = 100_000_000  # refuse larger images (decompression bombs); an option everywhere
STRETCH_PERCENTILES = (0.5, 99.5)  # robust range for >8-bit inputs
SUPPORTED = "PNG, JPEG, TIFF, BMP or WebP"

_SIGNATURES = (
    (b"\x89PNG\r\n\x1a\n", "PNG"),
    (b"\xff\xd8\xff", "JPEG"),
    (b"II*\x00", "TIFF"),
    (b"MM\x00*", "TIFF"),
    (b"II+\x00", "TIFF"),  # BigTIFF
    (b"MM\x00+", "TIFF"),
    (b"BM", "BMP"),
)
_EXIF_ORIENTATION = 0x0112
_EXIF_IFD = 0x8769
_EXIF_FOCAL_35MM = 0xA405


class ImageLoadError(ValueError):
    """The input is not a usable image; the message is meant for the user."""


@dataclass(frozen=True, eq=False)
class LoadedImage:
    """A decoded image.

    Attributes:
        original: decoded pixels with orientation applied, (H, W) or (H, W, C), native dtype.
        rgb: (H, W, 3) uint8 display/matching version of ``original``.
        name: file name or label, for messages and exports.
        format: detected container format ("PNG", "TIFF", ...).
        focal_35mm: EXIF FocalLengthIn35mmFilm when the file has it (for 3D views).
        sha256: hex digest of the file's bytes (``file_sha256``), the image's identity in
            the annotation store and in exports.
    """

    original: np.ndarray
    rgb: np.ndarray
    name: str
    format: str
    focal_35mm: float | None = None
    sha256: str = ""

    @property
    def width(self) -> int:
        return self.rgb.shape[1]

    @property
    def height(self) -> int:
        return self.rgb.shape[0]

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.width, self.height


def detect_format(data: bytes) -> str | None:
    """The container format from the file's first bytes, or None when unknown."""
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "WebP"
    for signature, name in _SIGNATURES:
        if data.startswith(signature):
            return name
    return None


def load_image(
    source: str | Path | bytes, *, name: str | None = None, max_pixels: int = DEFAULT_MAX_PIXELS
) -> LoadedImage:
    """Decode an image file (path or bytes).

    Raises:
        ImageLoadError: not an image, unsupported, truncated or corrupt, zero size,
            or more than ``max_pixels`` pixels.
    """
    if isinstance(source, bytes):
        data, label = source, name or "image"
    else:
        path = Path(source)
        label = name or path.name
        try:
            data = path.read_bytes()
        except OSError as error:
            raise ImageLoadError(f"{label}: cannot read the file ({error.strerror}).") from error
    if not data:
        raise ImageLoadError(f"{label}: the file is empty.")
    kind = detect_format(data)
    if kind is None:
        raise ImageLoadError(f"{label}: not a recognised image file (expected {SUPPORTED}).")
    if kind == "TIFF":
        pixels, focal = _decode_tiff(data, label, max_pixels), None
    else:
        pixels, focal = _decode_with_pillow(data, label, max_pixels)
    pixels.setflags(write=False)
    rgb = to_display_rgb(pixels)
    rgb.setflags(write=False)
    return LoadedImage(
        original=pixels,
        rgb=rgb,
        name=label,
        format=kind,
        focal_35mm=focal,
        sha256=hashlib.sha256(data).hexdigest(),
    )


def file_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes, read in blocks (the same digest as ``LoadedImage``)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _check_size(width: int, height: int, label: str, max_pixels: int) -> None:
    if width <= 0 or height <= 0:
        raise ImageLoadError(f"{label}: the image has zero size ({width}x{height}).")
    if width * height > max_pixels:
        raise ImageLoadError(
            f"{label}: {width}x{height} is {width * height / 1e6:.1f} megapixels, more than the "
            f"limit of {max_pixels / 1e6:.1f}; downscale it or raise the pixel limit."
        )


def _decode_with_pillow(
    data: bytes, label: str, max_pixels: int
) -> tuple[np.ndarray, float | None]:
    """Pixels with orientation applied, and the EXIF 35 mm focal length when present."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # size is checked below; odd metadata is not news
            image = Image.open(io.BytesIO(data))
            _check_size(image.width, image.height, label, max_pixels)
            exif = image.getexif()
            orientation = exif.get(_EXIF_ORIENTATION, 1)
            focal = exif.get_ifd(_EXIF_IFD).get(_EXIF_FOCAL_35MM) if exif else None
            image.load()
    except ImageLoadError:
        raise
    except Image.DecompressionBombError as error:
        raise ImageLoadError(f"{label}: refused as a decompression bomb ({error}).") from error
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as error:
        raise ImageLoadError(f"{label}: the file is truncated or corrupt ({error}).") from error
    return orient(_pillow_to_array(image), orientation), float(focal) if focal else None


def _pillow_to_array(image: Image.Image) -> np.ndarray:
    mode = image.mode
    if mode == "1":
        image = image.convert("L")
    elif mode in ("P", "PA"):
        image = image.convert("RGBA" if "transparency" in image.info or mode == "PA" else "RGB")
    elif mode == "LA":
        image = image.convert("RGBA")
    elif mode not in ("L", "RGB", "RGBA", "I", "F") and not mode.startswith("I;16"):
        image = image.convert("RGB")
    return np.array(image)


def _decode_tiff(data: bytes, label: str, max_pixels: int) -> np.ndarray:
    import tifffile

    try:
        with tifffile.TiffFile(io.BytesIO(data)) as tif:
            page = tif.pages[0]
            _check_size(page.imagewidth, page.imagelength, label, max_pixels)
            orientation_tag = page.tags.get("Orientation")
            orientation = int(orientation_tag.value) if orientation_tag else 1
            pixels = page.asarray()
            samples = page.samplesperpixel
    except ImageLoadError:
        raise
    except Exception:  # noqa: BLE001 - tifffile lacks a codec or the file is odd: try Pillow
        return _decode_with_pillow(data, label, max_pixels)[0]
    pixels = np.squeeze(pixels)
    if pixels.ndim == 3 and samples > 1 and pixels.shape[0] == samples != pixels.shape[-1]:
        pixels = np.moveaxis(pixels, 0, -1)  # planar configuration -> (H, W, C)
    if pixels.ndim not in (2, 3):
        raise ImageLoadError(f"{label}: unsupported TIFF layout with shape {pixels.shape}.")
    return orient(np.ascontiguousarray(pixels), orientation)


def orient(pixels: np.ndarray, orientation: int) -> np.ndarray:
    """Apply an EXIF/TIFF orientation code (1-8) to an (H, W[, C]) array."""
    operations = {
        1: lambda a: a,
        2: lambda a: a[:, ::-1],
        3: lambda a: a[::-1, ::-1],
        4: lambda a: a[::-1],
        5: lambda a: a.swapaxes(0, 1),
        6: lambda a: np.rot90(a, -1),
        7: lambda a: a.swapaxes(0, 1)[::-1, ::-1],
        8: lambda a: np.rot90(a, 1),
    }
    return np.ascontiguousarray(operations.get(orientation, operations[1])(pixels))


def to_display_rgb(pixels: np.ndarray, percentiles=STRETCH_PERCENTILES) -> np.ndarray:
    """(H, W, 3) uint8 RGB from any decoded array.

    Grey is replicated, alpha is composited over black, more than four channels keep
    the first three. uint8 data is used as is; any other dtype is stretched linearly
    between the given percentiles of its finite values.
    """
    pixels = np.asarray(pixels)
    if pixels.ndim == 3 and pixels.shape[2] == 1:
        pixels = pixels[..., 0]
    if pixels.ndim == 2:
        colour, alpha = pixels[..., None], None
    elif pixels.shape[2] in (2, 4):
        colour, alpha = pixels[..., :-1], pixels[..., -1:]
    else:
        colour, alpha = pixels[..., :3], None
    colour8 = _to_uint8(colour, percentiles)
    if alpha is not None:
        scale = 255.0 if alpha.dtype == np.uint8 else _full_scale(alpha.dtype)
        weight = np.clip(alpha.astype(np.float32) / scale, 0.0, 1.0)
        colour8 = np.round(colour8 * weight).astype(np.uint8)
    return np.ascontiguousarray(np.broadcast_to(colour8, (*colour8.shape[:2], 3)))


def _full_scale(dtype: np.dtype) -> float:
    return float(np.iinfo(dtype).max) if np.issubdtype(dtype, np.integer) else 1.0


def _to_uint8(values: np.ndarray, percentiles) -> np.ndarray:
    if values.dtype == np.uint8:
        return values
    if values.dtype == bool:
        return values.astype(np.uint8) * 255
    values = values.astype(np.float64)
    finite = np.isfinite(values)
    if not finite.any():
        return np.zeros(values.shape, np.uint8)
    low, high = np.percentile(values[finite], percentiles)
    if high <= low:
        high = low + 1.0
    stretched = (np.where(finite, values, low) - low) * (255.0 / (high - low))
    return np.clip(np.round(stretched), 0, 255).astype(np.uint8)
