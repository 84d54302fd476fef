"""Compiled loops (numba) of the region agreement (geometry.region): the rim of a silhouette
(its erosion and dilation by an ellipse) and the colour statistics of its two sides, which
the pose search measures at every pose it scores. Pixel centres lie at integer coordinates
(OpenCV's convention)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def mask_box(mask: np.ndarray) -> tuple[int, int, int, int, int]:
    """(count, y0, y1, x0, x1): how many pixels of mask (H, W) are set and the rows and
    columns of the first and last; count 0 (and the box empty) for an empty mask."""
    h, w = mask.shape
    count, y0, y1, x0, x1 = 0, h, -1, w, -1
    for y in range(h):
        for x in range(w):
            if mask[y, x]:
                count += 1
                y0, y1 = min(y0, y), max(y1, y)
                x0, x1 = min(x0, x), max(x1, x)
    return count, y0, y1, x0, x1


@njit(cache=True, nogil=True)
def band_agreement(bins: np.ndarray, inside: np.ndarray, band: np.ndarray, n_bins: int,
                   own: float) -> float:
    """geometry.region.region_agreement's score of the colour bins (H, W) of a rim's pixels,
    band (H, W) bool: those of inside (H, W) bool lie just inside the silhouette, the others
    just outside; 0 where either side has fewer than 10 pixels. own: 1 leaves each pixel out
    of its own histogram, 0 not. The rim's pixels are listed first, in raster order, and the
    histograms and posteriors run over the list, not the window twice over: the rim is a
    fraction of it."""
    h, w = bins.shape
    band_bins = np.empty(h * w, np.int64)
    band_inside = np.empty(h * w, np.bool_)
    count = 0
    for y in range(h):
        for x in range(w):
            if band[y, x]:
                band_bins[count], band_inside[count] = bins[y, x], inside[y, x]
                count += 1
    fg_count = np.zeros(n_bins)
    bg_count = np.zeros(n_bins)
    n_in, n_out = 0, 0
    for i in range(count):
        if band_inside[i]:
            fg_count[band_bins[i]] += 1.0
            n_in += 1
        else:
            bg_count[band_bins[i]] += 1.0
            n_out += 1
    if n_in < 10 or n_out < 10:
        return 0.0
    floor = 0.5 / n_bins  # so that a lone colour is not certain
    inside_right, outside_right = 0.0, 0.0
    for i in range(count):
        b = band_bins[i]
        if band_inside[i]:
            fg, bg = (fg_count[b] - own) / (n_in - own), bg_count[b] / n_out
            inside_right += (fg + floor) / (fg + bg + 2 * floor)
        else:
            fg, bg = fg_count[b] / n_in, (bg_count[b] - own) / (n_out - own)
            outside_right += (bg + floor) / (fg + bg + 2 * floor)
    return 0.5 * (inside_right / n_in + outside_right / n_out)


# A distance beyond any window (int16, as the distances: the rim compares them with reaches
# of a few pixels, and a window is at most a raster's side).
_FAR = 1 << 14


@njit(cache=True, nogil=True)
def _row_distances(window: np.ndarray):
    """(out_left, out_right, in_left, in_right) (h, w) int16: how many columns to the left
    (right) of each pixel of window (h, w) bool the nearest pixel of its row lies that is
    outside (False; the columns beyond the window count as outside) and inside (True; those
    beyond count as never: _FAR on); 0 for the pixel itself."""
    h, w = window.shape
    out_left = np.empty((h, w), np.int16)
    out_right = np.empty((h, w), np.int16)
    in_left = np.empty((h, w), np.int16)
    in_right = np.empty((h, w), np.int16)
    for y in range(h):
        last_out, last_in = -1, -_FAR
        for x in range(w):
            inside = window[y, x]
            last_out = last_out if inside else x
            last_in = x if inside else last_in
            out_left[y, x] = x - last_out
            in_left[y, x] = x - last_in
        next_out, next_in = w, w + _FAR
        for x in range(w - 1, -1, -1):
            inside = window[y, x]
            next_out = next_out if inside else x
            next_in = x if inside else next_in
            out_right[y, x] = next_out - x
            in_right[y, x] = next_in - x
    return out_left, out_right, in_left, in_right


@njit(cache=True, nogil=True)
def rim_agreement(bins: np.ndarray, mask: np.ndarray, band_px: int, spans: np.ndarray,
                  n_bins: int, own: float) -> float:
    """geometry.region.region_agreement's score of colour bins (H, W) and a silhouette
    (H, W) uint8 (rim_agreement_in_box with the silhouette's box, mask_box's); 0 for a
    silhouette of fewer than 10 pixels."""
    count, y0, y1, x0, x1 = mask_box(mask)
    if count < 10:
        return 0.0
    return rim_agreement_in_box(bins, mask, y0, y1, x0, x1, band_px, spans, n_bins, own)


@njit(cache=True, nogil=True)
def rim_agreement_in_box(bins: np.ndarray, mask: np.ndarray, ys0: int, ys1: int, xs0: int,
                         xs1: int, band_px: int, spans: np.ndarray, n_bins: int,
                         own: float) -> float:
    """rim_agreement of a silhouette (H, W) uint8 whose set pixels lie in rows ys0..ys1 and
    columns xs0..xs1 (the bounds of some; none where ys0 > ys1), its band the structuring
    element of `spans` (region.element_spans of OpenCV's ellipse of side 2 band_px + 1): in a
    window band_px + 1 beyond that box, the pixels inside whose element holds a pixel outside
    (OpenCV's erosion, outside the window counting empty) and those outside whose element
    holds one inside (dilation), then band_agreement of those pixels,
    which is 0 where either band has fewer than 10 pixels. Each element
    row is tested by the distance to the nearest such pixel of that row (_row_distances), a
    few comparisons a pixel, one element row at a time over whole rows of the window (a loop
    without branches, which the compiler vectorises)."""
    if (ys0 > ys1) | (xs0 > xs1):
        return 0.0
    h, w = mask.shape
    # The band lies within band_px of the silhouette's box: work on that window only.
    y0, y1 = max(ys0 - band_px - 1, 0), min(ys1 + band_px + 2, h)
    x0, x1 = max(xs0 - band_px - 1, 0), min(xs1 + band_px + 2, w)
    window = mask[y0:y1, x0:x1] != 0
    wh, ww = window.shape
    out_left, out_right, in_left, in_right = _row_distances(window)
    # hit: the pixel's element holds a pixel of the other side.
    hit = np.zeros((wh, ww), np.bool_)
    r = spans.shape[0] // 2
    for k in range(spans.shape[0]):
        reach_left, reach_right = np.int16(-spans[k, 0]), np.int16(spans[k, 1])
        for y in range(wh):
            row = y + k - r
            if (row < 0) | (row >= wh):  # rows off the window are empty
                for x in range(ww):
                    hit[y, x] |= window[y, x]
                continue
            for x in range(ww):
                inside = window[y, x]
                near_out = (out_left[row, x] <= reach_left) | (out_right[row, x] <= reach_right)
                near_in = (in_left[row, x] <= reach_left) | (in_right[row, x] <= reach_right)
                hit[y, x] |= (inside & near_out) | ((not inside) & near_in)
    return band_agreement(bins[y0:y1, x0:x1], window, hit, n_bins, own)
