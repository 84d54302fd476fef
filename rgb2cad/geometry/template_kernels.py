"""Compiled loops (numba) over a model's edge templates: every view at every roll on a photo's
edges (geometry.edge_templates.match_templates), some 28,800 templates a photo. Compiled at
their first call, cached where writable.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def roll_extremes(points: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """(V, R, 4) int64: of each view's points (V, P, 2), turned by each angle of angles (R,),
    the indices of those with the least and greatest x and the least and greatest y (the
    box that best_templates fits, from four points instead of all)."""
    n_views, n_points = points.shape[0], points.shape[1]
    out = np.zeros((n_views, angles.shape[0], 4), np.int64)
    for r in range(angles.shape[0]):
        c, s = math.cos(angles[r]), math.sin(angles[r])
        for v in range(n_views):
            low_x, high_x, low_y, high_y = np.inf, -np.inf, np.inf, -np.inf
            for i in range(n_points):
                x = c * points[v, i, 0] - s * points[v, i, 1]
                y = s * points[v, i, 0] + c * points[v, i, 1]
                if x < low_x:
                    low_x, out[v, r, 0] = x, i
                if x > high_x:
                    high_x, out[v, r, 1] = x, i
                if y < low_y:
                    low_y, out[v, r, 2] = y, i
                if y > high_y:
                    high_y, out[v, r, 3] = y, i
    return out


@njit(cache=True, nogil=True)
def best_templates(points: np.ndarray, normals: np.ndarray, valid: np.ndarray,
                   extremes: np.ndarray, angles: np.ndarray, box: np.ndarray, fx: float,
                   fy: float, closeness: np.ndarray, gradient: np.ndarray, count: int):
    """geometry.edge_templates.match_templates' best roll of each view: (score (V,), roll
    index (V,), scale (V,), offset (V, 2)) of the templates' points and normals (V, P, 2),
    valid (V,) bool, at each roll of angles (R,) (extremes from roll_extremes), fitted to
    box (x0, y0, x1, y1) through focal lengths fx, fy, on a photo's edge field (closeness
    (H, W) = exp(-d^2 / 2 tau^2) of the distance d to its edges, gradient (H, W, 2), unit).

    A point adds at most 1 (closeness x |cos|), so a roll's sum stops once it can no longer
    beat the view's best roll or enter the `count` best views so far: the `count` best views
    are exact (the first best roll of each, as argmax's), the others' scores lower bounds.
    Invalid views score 0 at roll 0."""
    n_views, n_points = points.shape[0], points.shape[1]
    h, w = closeness.shape
    best = np.zeros(n_views)
    best_roll = np.zeros(n_views, np.int64)
    scales = np.zeros(n_views)
    offsets = np.zeros((n_views, 2))
    kept = np.full(max(count, 1), -1.0)  # the best views' scores so far, ascending
    reach = 1.0 + 1e-5  # a point's most, with float32's rounding of unit vectors
    for v in range(n_views):
        top = -1.0
        for r in range(angles.shape[0] if valid[v] else 1):
            c, s = math.cos(angles[r]), math.sin(angles[r])
            a, b = extremes[v, r, 0], extremes[v, r, 1]
            low_x = c * points[v, a, 0] - s * points[v, a, 1]
            high_x = c * points[v, b, 0] - s * points[v, b, 1]
            a, b = extremes[v, r, 2], extremes[v, r, 3]
            low_y = s * points[v, a, 0] + c * points[v, a, 1]
            high_y = s * points[v, b, 0] + c * points[v, b, 1]
            scale = max((box[2] - box[0]) / max((high_x - low_x) * fx, 1e-9),
                        (box[3] - box[1]) / max((high_y - low_y) * fy, 1e-9))
            ox = (box[0] + box[2]) / 2 - scale * (low_x + high_x) / 2 * fx
            oy = (box[1] + box[3]) / 2 - scale * (low_y + high_y) / 2 * fy
            # The sum to beat: the view's best (ties keep the first roll) and the count-th
            # view's (with a margin far above the sums' rounding).
            need = max(top * n_points, kept[0] * n_points - 1e-9)
            total, cut = 0.0, False
            for i in range(n_points if valid[v] else 0):
                if total + (n_points - i) * reach < need:
                    cut = True
                    break
                x = c * points[v, i, 0] - s * points[v, i, 1]
                y = s * points[v, i, 0] + c * points[v, i, 1]
                col = round(x * scale * fx + ox)
                row = round(y * scale * fy + oy)
                if (col >= 0) & (col < w) & (row >= 0) & (row < h):
                    gx, gy = gradient[row, col, 0], gradient[row, col, 1]
                    nx, ny = normals[v, i, 0], normals[v, i, 1]
                    cos = c * (gx * nx + gy * ny) + s * (gy * nx - gx * ny)
                    total += closeness[row, col] * abs(cos)
            score = total / n_points if valid[v] else 0.0
            if (not cut) and (score > top):
                top = score
                best[v], best_roll[v], scales[v] = score, r, scale
                offsets[v, 0], offsets[v, 1] = ox, oy
        if valid[v] & (top > kept[0]):  # into the kept scores, in order
            j = 0
            while (j + 1 < kept.shape[0]) and (kept[j + 1] < top):
                kept[j] = kept[j + 1]
                j += 1
            kept[j] = top
    return best, best_roll, scales, offsets
