"""Reading photos: limits from the header before decoding, and crops of large photos."""

import struct
import zlib

import cv2
import numpy as np
import pytest

from rgb2cad.geometry.crop import crop_matrix, warp
from rgb2cad.images import MAX_PIXELS, InputError, image_size, read_image


def _png_header_only(path, width: int, height: int) -> None:
    """A valid PNG header that claims width x height, with almost no pixel data: what a
    decompression bomb looks like to a reader that trusts it."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header)
                     + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b""))


def test_read_image_is_rgb(tmp_path):
    bgr = np.zeros((40, 50, 3), np.uint8)
    bgr[..., 2] = 255  # red in OpenCV's order
    cv2.imwrite(str(tmp_path / "red.png"), bgr)
    rgb = read_image(tmp_path / "red.png")
    assert rgb.shape == (40, 50, 3) and rgb[0, 0].tolist() == [255, 0, 0]
    assert image_size(tmp_path / "red.png") == (50, 40)


@pytest.mark.parametrize(("width", "height", "says"), [
    (100_000, 100_000, "decompression bomb"),  # Pillow's own limit refuses it
    (13_000, 12_000, "156 Mpx, more than the 150 Mpx"),  # ours
])
def test_photos_claiming_too_many_pixels_are_refused_before_decoding(tmp_path, width, height,
                                                                     says):
    assert width * height > MAX_PIXELS
    path = tmp_path / "huge.png"
    _png_header_only(path, width, height)
    with pytest.raises(InputError, match=says) as caught:
        read_image(path)
    assert str(path) in str(caught.value) and "\n" not in str(caught.value)


def test_tiny_and_broken_photos_get_one_line_naming_the_file(tmp_path):
    cv2.imwrite(str(tmp_path / "one.png"), np.zeros((1, 1, 3), np.uint8))
    with pytest.raises(InputError, match=r"one.png: 1x1 is too small.*at least 32 px"):
        read_image(tmp_path / "one.png")
    (tmp_path / "junk.png").write_bytes(b"not an image")
    with pytest.raises(InputError, match="junk.png: unreadable image"):
        read_image(tmp_path / "junk.png")
    (tmp_path / "empty.jpg").write_bytes(b"")
    with pytest.raises(InputError, match="empty.jpg: unreadable image"):
        read_image(tmp_path / "empty.jpg")


def test_a_strong_reduction_averages_instead_of_skipping_pixels():
    # A 1-pixel checkerboard seen whole at 1/16: grey everywhere, where a linear warp alone
    # samples a few of the pixels and gives black or white.
    board = ((np.indices((4096, 4096)).sum(axis=0) % 2) * 255).astype(np.uint8)
    image = np.repeat(board[..., None], 3, axis=2)
    crop = warp(image, crop_matrix(4096, 4096, None, 256, 1.0), 256, nearest=False)
    assert abs(float(crop[8:-8, 8:-8].mean()) - 127.5) < 2
    assert float(crop[8:-8, 8:-8].std()) < 3


def test_a_strong_reduction_keeps_every_pixel_where_the_map_puts_it():
    # An image whose value is its own column, u / 16: after a reduction by 16 about a box,
    # each output pixel holds the column of the image point that the map sends there.
    width, height = 8000, 6000
    u = np.arange(width, dtype=np.float32) / 16
    image = np.repeat(np.broadcast_to(u, (height, width))[..., None], 3, axis=2)
    box = (1000.0, 2000.0, 5096.0, 4048.0)
    crop_from_image = crop_matrix(width, height, box, 256, 1.0)
    assert crop_from_image[0, 0] == pytest.approx(256 / 4096)
    crop = warp(image, crop_from_image, 256, nearest=False)
    for col in (10, 128, 245):
        u_image = (np.linalg.inv(crop_from_image) @ [col, 128, 1.0])[0]
        assert crop[128, col, 0] == pytest.approx(u_image / 16, abs=0.05)
