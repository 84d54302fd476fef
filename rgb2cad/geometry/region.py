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

from rgb2cad.geometry.raster_kernels import mask_box, split_agreement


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
    thinner than a pixel). `bins` from colour_bins with the same levels.

    With leave_one_out, each pixel's posterior comes from the histograms without it: a noisy
    photo's colours are each seen about once, so with itself counted every pixel looks like
    its own side and any silhouette splits them (near 1); without, chance gives 0.5. The
    ranking of poses on an ordinary photo hardly changes; the level at chance does."""
    m = np.ascontiguousarray(mask, dtype=np.uint8)
    count, ys0, ys1, xs0, xs1 = mask_box(m)
    if count < 10:
        return 0.0
    h, w = mask.shape
    # The band lies within band_px of the silhouette's box: work on that window only.
    y0, y1 = max(ys0 - band_px - 1, 0), min(ys1 + band_px + 2, h)
    x0, x1 = max(xs0 - band_px - 1, 0), min(xs1 + band_px + 2, w)
    m, b = m[y0:y1, x0:x1], np.ascontiguousarray(bins[y0:y1, x0:x1])
    inside = m.astype(bool)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * band_px + 1, 2 * band_px + 1))
    # Outside the image counts as background, so a mask touching the border erodes there.
    inner = inside & ~cv2.erode(m, kernel, borderType=cv2.BORDER_CONSTANT,
                                borderValue=0).astype(bool)
    outer = cv2.dilate(m, kernel).astype(bool) & ~inside
    # A pixel's posterior of its own side from the two histograms (split_agreement).
    return float(split_agreement(b, inner, outer, levels ** 3,
                                 1.0 if leave_one_out else 0.0))
