import io
import struct
import zlib

import numpy as np
import pytest
import tifffile
from PIL import Image, ImageOps

from matchers.imageio import ImageLoadError, load_image, to_display_rgb


def png_bytes(array: np.ndarray, **save) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="PNG", **save)
    return buffer.getvalue()


def encoded(image: Image.Image, fmt: str, **save) -> bytes:
    buffer = io.BytesIO()
    image.save(buffer, format=fmt, **save)
    return buffer.getvalue()


def tiff_bytes(*pages: np.ndarray, **write) -> bytes:
    buffer = io.BytesIO()
    with tifffile.TiffWriter(buffer) as tif:
        for page in pages:
            tif.write(page, **write)
    return buffer.getvalue()


def png_header_only(width: int, height: int) -> bytes:
    """A PNG whose header claims width x height, with no pixel data."""

    def chunk(kind: bytes, payload: bytes) -> bytes:
        return (
            struct.pack(">I", len(payload))
            + kind
            + payload
            + struct.pack(">I", zlib.crc32(kind + payload))
        )

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IEND", b"")


RNG = np.random.default_rng(0)
RGB = RNG.integers(0, 255, (30, 40, 3), dtype=np.uint8)


def test_rgb_png_round_trip(tmp_path):
    path = tmp_path / "a.png"
    path.write_bytes(png_bytes(RGB))
    image = load_image(path)
    np.testing.assert_array_equal(image.rgb, RGB)
    assert image.size == (40, 30) and image.format == "PNG" and image.name == "a.png"
    assert not image.rgb.flags.writeable


def test_grey_is_replicated():
    grey = RGB[..., 0]
    image = load_image(png_bytes(grey))
    assert image.original.shape == (30, 40)
    np.testing.assert_array_equal(image.rgb, np.dstack([grey] * 3))


def test_rgba_composites_over_black():
    rgba = np.dstack([RGB, np.full((30, 40), 255, np.uint8)])
    rgba[:10, :, 3] = 0
    image = load_image(png_bytes(rgba))
    assert image.original.shape == (30, 40, 4)
    assert (image.rgb[:10] == 0).all()
    np.testing.assert_array_equal(image.rgb[10:], RGB[10:])


def test_palette_with_and_without_transparency():
    palette_image = Image.fromarray(RGB).convert("P", palette=Image.Palette.ADAPTIVE, colors=16)
    plain = load_image(encoded(palette_image, "PNG"))
    assert plain.rgb.shape == (30, 40, 3)
    np.testing.assert_array_equal(plain.rgb, np.array(palette_image.convert("RGB")))
    transparent = load_image(encoded(palette_image, "PNG", transparency=0))
    assert transparent.original.shape == (30, 40, 4)


def test_16bit_png_is_stretched_by_percentiles():
    ramp = np.tile(np.linspace(1000, 3000, 40), (30, 1)).astype(np.uint16)
    image = load_image(encoded(Image.fromarray(ramp), "PNG"))
    assert image.original.dtype in (np.uint16, np.int32) and image.original.max() == 3000
    assert image.rgb.min() == 0 and image.rgb.max() == 255
    assert (np.diff(image.rgb[0, :, 0].astype(int)) >= 0).all()  # monotonic


def test_16bit_tiff_keeps_original_and_stretches():
    data = (RNG.random((50, 60)) * 4000 + 20000).astype(np.uint16)
    data[0, 0] = 65535  # a hot pixel must not flatten the stretch
    image = load_image(tiff_bytes(data))
    assert image.format == "TIFF" and image.original.dtype == np.uint16
    np.testing.assert_array_equal(image.original, data)
    assert image.rgb[..., 0].std() > 50


def test_float_tiff_with_nan():
    data = RNG.random((20, 20)).astype(np.float32) * 300 - 40
    data[3, 3] = np.nan
    image = load_image(tiff_bytes(data))
    assert image.original.dtype == np.float32 and image.rgb.shape == (20, 20, 3)
    assert image.rgb[3, 3, 0] == 0


def test_multipage_tiff_reads_first_page():
    first, second = np.zeros((10, 12), np.uint8), np.full((10, 12), 200, np.uint8)
    image = load_image(tiff_bytes(first, second))
    np.testing.assert_array_equal(image.original, first)


def test_planar_rgb_tiff_is_channels_last():
    planar = np.moveaxis(RGB, -1, 0).copy()
    image = load_image(tiff_bytes(planar, planarconfig="separate", photometric="rgb"))
    np.testing.assert_array_equal(image.rgb, RGB)


@pytest.mark.parametrize(
    "fmt,kwargs", [("BMP", {}), ("WEBP", {"lossless": True}), ("JPEG", {"quality": 95})]
)
def test_other_formats(fmt, kwargs):
    smooth = np.dstack([np.tile(np.linspace(0, 255, 40), (30, 1))] * 3).astype(np.uint8)
    image = load_image(encoded(Image.fromarray(smooth), fmt, **kwargs))
    assert image.rgb.shape == (30, 40, 3) and image.format == fmt.replace("WEBP", "WebP")
    tolerance = 3 if fmt == "JPEG" else 0
    assert np.abs(image.rgb.astype(int) - smooth).mean() <= tolerance


@pytest.mark.parametrize("orientation", range(1, 9))
def test_exif_orientation_matches_pillow(orientation):
    picture = Image.fromarray(RGB)
    exif = picture.getexif()
    exif[0x0112] = orientation
    data = encoded(picture, "PNG", exif=exif)
    expected = np.array(ImageOps.exif_transpose(Image.open(io.BytesIO(data))).convert("RGB"))
    np.testing.assert_array_equal(load_image(data).rgb, expected)


def test_display_of_many_channels_keeps_first_three():
    data = RNG.integers(0, 255, (5, 6, 7), dtype=np.uint8)
    np.testing.assert_array_equal(to_display_rgb(data), data[..., :3])


# Refused inputs: one test per case, each with a message for the user.


def test_refuses_text_file(tmp_path):
    path = tmp_path / "notes.png"
    path.write_text("this is not an image")
    with pytest.raises(ImageLoadError, match="not a recognised image"):
        load_image(path)


def test_refuses_empty_file():
    with pytest.raises(ImageLoadError, match="empty"):
        load_image(b"", name="empty.png")


def test_refuses_missing_file(tmp_path):
    with pytest.raises(ImageLoadError, match="cannot read"):
        load_image(tmp_path / "absent.png")


@pytest.mark.parametrize("fmt", ["PNG", "JPEG", "WEBP"])
def test_refuses_truncated_file(fmt):
    data = encoded(Image.fromarray(RNG.integers(0, 255, (200, 200, 3), dtype=np.uint8)), fmt)
    with pytest.raises(ImageLoadError, match="truncated or corrupt"):
        load_image(data[: len(data) // 2])


def test_refuses_corrupt_tiff():
    data = tiff_bytes(RGB[..., 0])
    with pytest.raises(ImageLoadError):
        load_image(data[:16] + b"\x00" * 20)


def test_refuses_zero_size():
    with pytest.raises(ImageLoadError, match="zero size|corrupt"):
        load_image(png_header_only(0, 10))


def test_refuses_more_pixels_than_the_limit():
    with pytest.raises(ImageLoadError, match="megapixels"):
        load_image(png_bytes(RGB), max_pixels=1000)


def test_refuses_decompression_bomb_before_decoding():
    with pytest.raises(ImageLoadError, match="decompression bomb"):
        load_image(png_header_only(100_000, 100_000))


def test_refuses_huge_tiff_before_decoding():
    with pytest.raises(ImageLoadError, match="megapixels"):
        load_image(tiff_bytes(np.zeros((100, 100), np.uint8)), max_pixels=5000)


def test_exif_35mm_focal_length_is_kept():
    picture = Image.fromarray(RGB)
    exif = picture.getexif()
    exif.get_ifd(0x8769)[0xA405] = 28
    image = load_image(encoded(picture, "JPEG", exif=exif))
    assert image.focal_35mm == 28.0
    assert load_image(encoded(picture, "PNG")).focal_35mm is None
