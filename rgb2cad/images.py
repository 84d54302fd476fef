"""Reading users' images, and the one error for inputs that cannot be used.

Beside `geometry` at the bottom of the layers: it imports nothing else of rgb2cad.

A photo's size is read from its header before any pixel is decoded, so that a decompression
bomb (a small file that claims billions of pixels) is refused at no cost, and so is a photo
too small to show an object to the network.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import cv2
import numpy as np

# The largest photo accepted, pixels: 150 Mpx admits every camera on sale (the largest,
# 100-102 Mpx medium format) and decodes to 450 MB of RGB.
MAX_PIXELS = 150_000_000
# The smallest side accepted, pixels: the network sees its input in cells of 16 pixels, and a
# photo of fewer than two cells across holds no object it could describe.
MIN_SIDE = 32


class InputError(ValueError):
    """An input that cannot be used (an unreadable image, a box outside it, a missing depth
    image); the message names the file or option and the fix."""


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image file from its header, decoding no pixels; InputError
    naming the file where it is not an image that Pillow knows."""
    from PIL import Image, UnidentifiedImageError

    with warnings.catch_warnings():
        # Pillow warns (and past twice its own limit refuses) on large photos; ours is below.
        warnings.simplefilter("ignore", Image.DecompressionBombWarning)
        try:
            with Image.open(path) as image:
                return image.size
        except Image.DecompressionBombError:
            raise InputError(f"{path}: claims far more than the {MAX_PIXELS / 1e6:.0f} Mpx "
                             "accepted (a huge photo or a decompression bomb); resize it or "
                             "crop it around the object") from None
        except (UnidentifiedImageError, OSError, ValueError, SyntaxError):
            raise InputError(f"{path}: unreadable image; check the file is a PNG or JPEG") \
                from None


def check_image_size(path: Path, width: int, height: int) -> None:
    """InputError naming the file where width x height is outside [MIN_SIDE, MAX_PIXELS]."""
    if width * height > MAX_PIXELS:
        raise InputError(f"{path}: {width}x{height} is {width * height / 1e6:.0f} Mpx, more "
                         f"than the {MAX_PIXELS / 1e6:.0f} Mpx accepted; resize it or crop "
                         "it around the object")
    if min(width, height) < MIN_SIDE:
        raise InputError(f"{path}: {width}x{height} is too small; a photo needs at least "
                         f"{MIN_SIDE} px on each side")


def read_image(path: Path) -> np.ndarray:
    """RGB (H, W, 3) uint8 of an image file; InputError naming the file if unreadable, a
    decompression bomb, larger than MAX_PIXELS or smaller than MIN_SIDE."""
    width, height = image_size(path)
    check_image_size(path, width, height)
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"{path}: unreadable image; check the file is a PNG or JPEG")
    # In place: a copy would double the memory of a large photo.
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB, dst=bgr)
