"""Pixel maps of crops and resizes (K travels through them: K_new = new_from_old @ K), and
the boxes they are built around. Pixel centres at integers (docs/conventions.md)."""

from __future__ import annotations

import cv2
import numpy as np

Box = tuple[float, float, float, float]  # x0, y0, x1, y1 in image pixels
AREA_BELOW = 0.25  # scale under which warp reduces by area first (4x and more)


def scale_crop_matrix(x0: float, y0: float, crop: float, out_size: int) -> np.ndarray:
    """(3, 3) pixel map from an image to the `out_size` square resampled from its square crop
    with top-left pixel centre (x0, y0) and side `crop` pixels, in OpenCV pixel coordinates
    (pixel centres at integers): u' = (u - x0 + 0.5) * s - 0.5 with s = out_size / crop."""
    s = out_size / crop
    return np.array([[s, 0.0, (0.5 - x0) * s - 0.5], [0.0, s, (0.5 - y0) * s - 0.5],
                     [0.0, 0.0, 1.0]])


def crop_matrix(width: int, height: int, bbox: Box | None, size: int,
                margin: float) -> np.ndarray:
    """crop_from_image (3, 3): the square around the box (margin x its longer side), or the
    whole width x height image where bbox is None, onto a size x size input. The box must be
    valid (x0 < x1, y0 < y1); callers check it against the image."""
    if bbox is None:
        cx, cy, side = (width - 1) / 2, (height - 1) / 2, float(max(width, height))
    else:
        x0, y0, x1, y1 = bbox
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        side = margin * max(x1 - x0, y1 - y0)
    return scale_crop_matrix(cx - side / 2 + 0.5, cy - side / 2 + 0.5, side, size)


def warp(image: np.ndarray, new_from_old: np.ndarray, out_size: int, nearest: bool) -> np.ndarray:
    """Resample `image` (H, W[, C]) through the pixel map (3, 3) onto an out_size square.
    A colour image reduced more than AREA_BELOW times is first reduced by area over the part
    that the square sees: a linear warp alone would skip most pixels (aliasing), and the work
    stays that of the square whatever the photo's size."""
    flags = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    if not nearest and abs(new_from_old[0, 0]) < AREA_BELOW:
        image, new_from_old = _area_reduced(image, new_from_old, out_size)
    return cv2.warpAffine(image, new_from_old[:2], (out_size, out_size), flags=flags,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _area_reduced(image: np.ndarray, new_from_old: np.ndarray,
                  out_size: int) -> tuple[np.ndarray, np.ndarray]:
    """The part of `image` that the out_size square of new_from_old (3, 3) sees, reduced by
    area to about the square's scale, and the pixel map from that reduction to the square."""
    h, w = image.shape[:2]
    corners = np.linalg.inv(new_from_old) @ np.array(
        [[-0.5, out_size - 0.5, -0.5, out_size - 0.5],
         [-0.5, -0.5, out_size - 0.5, out_size - 0.5], [1.0, 1.0, 1.0, 1.0]])
    x0, y0 = (max(0, int(np.floor(v.min())) - 1) for v in corners[:2])
    x1 = min(w, int(np.ceil(corners[0].max())) + 2)
    y1 = min(h, int(np.ceil(corners[1].max())) + 2)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return image, new_from_old
    scale = abs(new_from_old[0, 0])
    new_w, new_h = max(1, round((x1 - x0) * scale)), max(1, round((y1 - y0) * scale))
    reduced = cv2.resize(image[y0:y1, x0:x1], (new_w, new_h), interpolation=cv2.INTER_AREA)
    # cv2.resize maps pixel centres as u_r = (u - x0 + 0.5) * new_w / (x1 - x0) - 0.5.
    sx, sy = new_w / (x1 - x0), new_h / (y1 - y0)
    reduced_from_old = np.array([[sx, 0.0, (0.5 - x0) * sx - 0.5],
                                 [0.0, sy, (0.5 - y0) * sy - 0.5], [0.0, 0.0, 1.0]])
    return reduced, new_from_old @ np.linalg.inv(reduced_from_old)


def bbox_of_mask(mask: np.ndarray) -> Box | None:
    """The box (x0, y0, x1, y1), pixel indices, of a mask's (H, W) true pixels; None if none."""
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        return None
    return float(cols.min()), float(rows.min()), float(cols.max()), float(rows.max())
