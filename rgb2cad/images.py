"""Reading users' images, and the one error for inputs that cannot be used.

Beside `geometry` at the bottom of the layers: it imports nothing else of rgb2cad.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


class InputError(ValueError):
    """An input that cannot be used (an unreadable image, a box outside it, a missing depth
    image); the message names the file or option and the fix."""


def read_image(path: Path) -> np.ndarray:
    """RGB (H, W, 3) uint8 of an image file; InputError naming the file if unreadable."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"{path}: unreadable image; check the file is a PNG or JPEG")
    return bgr[..., ::-1].copy()
