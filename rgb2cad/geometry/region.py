"""How well a model's silhouette at a pose splits a photo's colours (beyond the paper).

A textureless object still differs in colour from what lies around it. Along the rim of the
silhouette of the right pose, the pixels just inside look like one another and unlike those
just outside; a wrong pose (a flat tool turned end for end, a screwdriver rolled about its
axis) puts background inside the rim and object outside, and its colour histograms overlap.
This is the global region statistic of region-based trackers (PWP3D, RBOT), measured once per
pose instead of followed down its gradient.

    bins = colour_bins(crop_rgb)                      # once per photo crop
    score = region_agreement(bins, silhouette)        # per pose
"""

from __future__ import annotations

import cv2
import numpy as np

from rgb2cad.geometry.region_kernels import rim_agreement


def colour_bins(rgb: np.ndarray, levels: int = 16) -> np.ndarray:
    """Each pixel's colour bin (H, W) int64 in [0, levels ** 3) of an image (H, W, 3) uint8,
    quantised to `levels` per channel."""
    q = (rgb.astype(np.int64) * levels) // 256
    return (q[..., 0] * levels + q[..., 1]) * levels + q[..., 2]


def region_agreement(bins: np.ndarray, mask: np.ndarray, band_px: int = 6,
                     levels: int = 16, leave_one_out: bool = False) -> float:
    """How cleanly a silhouette (H, W) bool splits the colours of the rim around it, in
    [0, 1]: colour histograms of the band band_px wide just inside (foreground) and just
    outside (background), each pixel's posterior of its own side from them (p_f / (p_f + p_b)
    inside, the rest outside), averaged over each side and the two sides averaged. 0.5 means
    no split; 0 where either band has fewer than 10 pixels (a silhouette off the image or
    thinner than a pixel). `bins` from colour_bins with the same levels. The bands are
    OpenCV's erosion and dilation by an ellipse of side 2 band_px + 1, outside the image
    counting as background (a compiled loop, region_kernels.rim_agreement).

    With leave_one_out, each pixel's posterior comes from the histograms without it: a noisy
    photo's colours are each seen about once, so with itself counted every pixel looks like
    its own side and any silhouette splits them (near 1); without, chance gives 0.5. The
    ranking of poses on an ordinary photo hardly changes; the level at chance does."""
    return float(rim_agreement(np.ascontiguousarray(bins, dtype=np.int64),
                               np.ascontiguousarray(mask, dtype=np.uint8), band_px,
                               band_spans(band_px), levels ** 3,
                               1.0 if leave_one_out else 0.0))


def band_spans(band_px: int) -> np.ndarray:
    """element_spans of OpenCV's ellipse of side 2 band_px + 1, the rim's band."""
    return element_spans(cv2.getStructuringElement(cv2.MORPH_ELLIPSE,
                                                   (2 * band_px + 1, 2 * band_px + 1)))


def element_spans(element: np.ndarray) -> np.ndarray:
    """(2r + 1, 2) int64 the first and last column offset (first <= 0 <= last) of each row of
    a structuring element (2r + 1, 2r + 1) whose rows are each one run through the centre
    column (an ellipse's), as region_kernels.rim_agreement takes it; ValueError for another
    shape."""
    size = element.shape[0]
    r = size // 2
    spans = np.zeros((size, 2), np.int64)
    for row in range(size):
        on = np.flatnonzero(element[row])
        if len(on) == 0 or len(on) != on[-1] - on[0] + 1 or on[0] > r or on[-1] < r:
            raise ValueError("each row of the element must be one run through its centre")
        spans[row] = on[0] - r, on[-1] - r
    return spans
