"""The object's box in a photo that comes without one (beyond the paper).

Estimation crops the photo around the object's box, and the edge templates scale to it. A
photo without a box is first seen whole: the keypoint map's largest blob of cells gives a
coarse box (a cell is 1/16 of the image), and GrabCut, started from that box a little grown,
tightens it to the object's pixels.

    coarse = keypoint_map_box(prob_map, crop_from_image, input_size)   # or None
    box = grabcut_box(rgb, coarse)
"""

from __future__ import annotations

import cv2
import numpy as np

from rgb2cad.geometry.crop import Box, bbox_of_mask


def keypoint_map_box(prob_map: np.ndarray, crop_from_image: np.ndarray, input_size: int,
                     min_score: float = 0.5) -> Box | None:
    """The image box of the largest 8-connected blob of cells of a keypoint map (h, w) that
    score min_score or more; the map covers the network input (input_size px square) that
    crop_from_image (3, 3) maps the image onto. None where no cell scores that much."""
    cells = _largest_blob_box(prob_map >= min_score)
    if cells is None:
        return None
    c0, r0, c1, r1 = cells
    stride = input_size / prob_map.shape[1]
    # The blob's outer edges in input pixels (pixel centres at integers), then in the image.
    edges = np.array([[c0 * stride - 0.5, (c1 + 1) * stride - 0.5],
                      [r0 * stride - 0.5, (r1 + 1) * stride - 0.5],
                      [1.0, 1.0]])
    x, y, _ = np.linalg.inv(crop_from_image) @ edges
    return float(x[0]), float(y[0]), float(x[1]), float(y[1])


GRABCUT_SIDE = 1024  # GrabCut sees a photo reduced to at most this side, px


def grabcut_box(image: np.ndarray, box: Box, grow: float = 1.2, iterations: int = 4,
                seed: int = 0) -> Box:
    """The box of the largest foreground blob that GrabCut finds in an image (H, W, 3) uint8
    inside `box` grown by `grow` about its centre (and clipped to the image); `box` itself
    where GrabCut finds nothing. A photo larger than GRABCUT_SIDE is searched on a copy
    reduced to that side: GrabCut's graph grows with the pixels (some 200 bytes each), and a
    box needs no more resolution than that."""
    h, w = image.shape[:2]
    scale = min(1.0, GRABCUT_SIDE / max(h, w))
    if scale < 1.0:
        small = cv2.resize(image, (max(1, round(w * scale)), max(1, round(h * scale))),
                           interpolation=cv2.INTER_AREA)
        sx, sy = small.shape[1] / w, small.shape[0] / h
        # Pixel centres at integers: u_small = (u + 0.5) * s - 0.5, and back.
        x0, y0, x1, y1 = ((box[0] + 0.5) * sx - 0.5, (box[1] + 0.5) * sy - 0.5,
                          (box[2] + 0.5) * sx - 0.5, (box[3] + 0.5) * sy - 0.5)
        found = _grabcut_box(small, (x0, y0, x1, y1), grow, iterations, seed)
        if found is None:
            return box
        # The blob's outer pixel edges, as the indices of the first and last full pixels.
        return (found[0] / sx, found[1] / sy, (found[2] + 1) / sx - 1, (found[3] + 1) / sy - 1)
    found = _grabcut_box(image, box, grow, iterations, seed)
    return box if found is None else found


def _grabcut_box(image: np.ndarray, box: Box, grow: float, iterations: int,
                 seed: int) -> Box | None:
    """grabcut_box at the image's own resolution; None where GrabCut finds nothing."""
    h, w = image.shape[:2]
    x0, y0, x1, y1 = box
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    half_w, half_h = grow * (x1 - x0) / 2, grow * (y1 - y0) / 2
    left, top = int(max(0, np.floor(cx - half_w))), int(max(0, np.floor(cy - half_h)))
    right, bottom = int(min(w - 1, np.ceil(cx + half_w))), int(min(h - 1, np.ceil(cy + half_h)))
    if right - left < 4 or bottom - top < 4:
        return None
    mask = np.zeros((h, w), np.uint8)
    background, foreground = np.zeros((1, 65)), np.zeros((1, 65))
    cv2.setRNGSeed(seed)  # GrabCut's colour models start from k-means: the same box each run
    cv2.grabCut(np.ascontiguousarray(image[..., ::-1]), mask,
                (left, top, right - left, bottom - top), background, foreground, iterations,
                cv2.GC_INIT_WITH_RECT)
    return _largest_blob_box((mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD))


def _largest_blob_box(mask: np.ndarray) -> Box | None:
    """The box (x0, y0, x1, y1), pixel indices, of the largest 8-connected blob of a mask
    (H, W) bool; None where it is empty."""
    blobs, label, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8),
                                                              connectivity=8)
    if blobs < 2:
        return None
    return bbox_of_mask(label == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA])))
