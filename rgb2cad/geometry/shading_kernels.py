"""Compiled loop (numba) of the shading agreement (geometry.shading): the pose search shades
hundreds of poses a photo, and numpy's normals and least squares over whole maps took 3 ms
a 128 px pose. One pass over the region's pixels computes each normal where it is needed
and gathers the normal equations of the affine fit."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def shading_sums(image: np.ndarray, depth: np.ndarray, K: np.ndarray,
                 region: np.ndarray, order: int = 1) -> tuple:
    """The sums of the fit of the colours by the real spherical harmonics of the normal n up
    to `order` (1: 1, n (T = 4 terms); 2: those and n0 n1, n0 n2, n1 n2, n0^2 - n1^2,
    3 n2^2 - 1 (T = 9)) over the pixels of region (H, W) bool whose normals (central
    differences of depth (H, W) back-projected through K (3, 3), the depth branch's of
    model.encoding) are valid: (total, unexplained, gram (T, T), moments (T, C), squares
    (C,), count). The colours (H, W, C) are taken about the region's mean; total is their
    spread over the region, unexplained the spread of the region's pixels without a valid
    normal, gram and moments the normal equations' X^T X and X^T y of the others (count of
    them), squares their sum of y^2 per channel."""
    h, w = depth.shape
    channels = image.shape[2]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    mean = np.zeros(channels)
    pixels = 0
    for y in range(h):
        for x in range(w):
            if region[y, x]:
                pixels += 1
                for c in range(channels):
                    mean[c] += image[y, x, c]
    if pixels > 0:
        mean /= pixels
    total = 0.0
    unexplained = 0.0
    terms = 4 if order == 1 else 9
    gram = np.zeros((terms, terms))
    moments = np.zeros((terms, channels))
    squares = np.zeros(channels)
    colour = np.zeros(channels)
    design = np.zeros(terms)
    count = 0
    for y in range(h):
        for x in range(w):
            if not region[y, x]:
                continue
            spread = 0.0
            for c in range(channels):
                colour[c] = image[y, x, c] - mean[c]
                spread += colour[c] * colour[c]
            total += spread
            valid = (0 < y < h - 1 and 0 < x < w - 1 and depth[y, x] > 0
                     and depth[y, x - 1] > 0 and depth[y, x + 1] > 0
                     and depth[y - 1, x] > 0 and depth[y + 1, x] > 0)
            if not valid:
                unexplained += spread
                continue
            zl, zr, zu, zd = depth[y, x - 1], depth[y, x + 1], depth[y - 1, x], depth[y + 1, x]
            # Back-projected neighbours: X = (u - cx) / fx * z, Y = (v - cy) / fy * z, Z = z.
            du0 = ((x + 1 - cx) * zr - (x - 1 - cx) * zl) / fx
            du1 = (y - cy) * (zr - zl) / fy
            du2 = zr - zl
            dv0 = (x - cx) * (zd - zu) / fx
            dv1 = ((y + 1 - cy) * zd - (y - 1 - cy) * zu) / fy
            dv2 = zd - zu
            n0 = dv1 * du2 - dv2 * du1
            n1 = dv2 * du0 - dv0 * du2
            n2 = dv0 * du1 - dv1 * du0
            norm = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2) + 1e-12
            n0, n1, n2 = n0 / norm, n1 / norm, n2 / norm
            design[0], design[1], design[2], design[3] = 1.0, n0, n1, n2
            if order > 1:
                design[4], design[5], design[6] = n0 * n1, n0 * n2, n1 * n2
                design[7], design[8] = n0 * n0 - n1 * n1, 3.0 * n2 * n2 - 1.0
            for i in range(terms):
                for j in range(terms):
                    gram[i, j] += design[i] * design[j]
                for c in range(channels):
                    moments[i, c] += design[i] * colour[c]
            for c in range(channels):
                squares[c] += colour[c] * colour[c]
            count += 1
    return total, unexplained, gram, moments, squares, count
