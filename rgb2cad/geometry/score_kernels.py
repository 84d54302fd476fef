"""The edge search's whole score of a pose in one compiled call (numba): the silhouette and
its fit to the keypoint map, the region agreement of its rim and the evidence of the model's
visible edges, each the kernel that the separate Python functions call
(geometry.silhouette, geometry.region, geometry.edges). One call instead of some twenty
keeps the Python between the loops, a third of a score's time, out of the search, and
holds no lock, so that searches from several starts run on several cores at once.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rgb2cad.geometry.edge_kernels import edge_samples, evidence_sum
from rgb2cad.geometry.raster_kernels import (
    block_means,
    fill_mesh,
    mask_box,
    min_depth,
    project_vertices,
    soft_iou_of,
    split_agreement,
    z_buffer_mesh,
)


def element_spans(element: np.ndarray) -> np.ndarray:
    """(2r + 1, 2) int64 the first and last column offset (first <= 0 <= last) of each row of
    a structuring element (2r + 1, 2r + 1) whose rows are each one run through the centre
    column (an ellipse's), as rim_agreement takes it; ValueError for another shape."""
    size = element.shape[0]
    r = size // 2
    spans = np.zeros((size, 2), np.int64)
    for row in range(size):
        on = np.flatnonzero(element[row])
        if (len(on) == 0 or len(on) != on[-1] - on[0] + 1 or on[0] > r or on[-1] < r):
            raise ValueError("each row of the element must be one run through its centre")
        spans[row] = on[0] - r, on[-1] - r
    return spans


_FAR = 1 << 40  # a distance beyond any window


@njit(cache=True, nogil=True)
def _row_distances(window: np.ndarray, want: bool, off_counts: bool):
    """(left, right) (h, w) int64: how many columns to the left (right) of each pixel of
    window (h, w) bool the nearest pixel of its row that is `want` lies (0: itself); with
    off_counts, the columns beyond the window count as `want`, else as never."""
    h, w = window.shape
    left = np.empty((h, w), np.int64)
    right = np.empty((h, w), np.int64)
    for y in range(h):
        last = -1 if off_counts else -_FAR
        for x in range(w):
            if window[y, x] == want:
                last = x
            left[y, x] = x - last
        following = w if off_counts else w + _FAR
        for x in range(w - 1, -1, -1):
            if window[y, x] == want:
                following = x
            right[y, x] = following - x
    return left, right


@njit(cache=True, nogil=True)
def rim_agreement(bins: np.ndarray, mask: np.ndarray, band_px: int, spans: np.ndarray,
                  n_bins: int, own: float) -> float:
    """geometry.region.region_agreement of colour bins (H, W) and a silhouette (H, W)
    uint8, its band the structuring element of `spans` (element_spans of OpenCV's ellipse of
    side 2 band_px + 1): in the same window about the silhouette's box, the pixels inside
    whose element holds a pixel outside (OpenCV's erosion, outside the window counting
    empty) and those outside whose element holds one inside (dilation), then
    split_agreement. Each element row is tested by the distance to the nearest such pixel
    of that row (_row_distances), a few comparisons a pixel."""
    count, ys0, ys1, xs0, xs1 = mask_box(mask)
    if count < 10:
        return 0.0
    h, w = mask.shape
    y0, y1 = max(ys0 - band_px - 1, 0), min(ys1 + band_px + 2, h)
    x0, x1 = max(xs0 - band_px - 1, 0), min(xs1 + band_px + 2, w)
    window = mask[y0:y1, x0:x1] != 0
    wh, ww = window.shape
    out_left, out_right = _row_distances(window, False, True)
    in_left, in_right = _row_distances(window, True, False)
    inner = np.zeros((wh, ww), np.bool_)
    outer = np.zeros((wh, ww), np.bool_)
    r = spans.shape[0] // 2
    for y in range(wh):
        for x in range(ww):
            inside = window[y, x]
            hit = False
            for k in range(spans.shape[0]):
                row = y + k - r
                reach_left, reach_right = -spans[k, 0], spans[k, 1]
                if (row < 0) | (row >= wh):
                    hit = hit | inside  # rows off the window are empty
                elif inside:
                    hit = hit | (out_left[row, x] <= reach_left) | (out_right[row, x]
                                                                     <= reach_right)
                else:
                    hit = hit | (in_left[row, x] <= reach_left) | (in_right[row, x]
                                                                   <= reach_right)
            inner[y, x] = inside & hit
            outer[y, x] = (not inside) & hit
    return split_agreement(bins[y0:y1, x0:x1], inner, outer, n_bins, own)


@njit(cache=True, nogil=True)
def edge_pose_score(pose: np.ndarray,
                    fit_vertices: np.ndarray, fit_faces: np.ndarray, fit_sign: int,
                    K_fit: np.ndarray, side: int, prob_map: np.ndarray,
                    bins: np.ndarray, band_px: int, spans: np.ndarray, n_bins: int,
                    end_points: np.ndarray, ends: np.ndarray, adjacent: np.ndarray,
                    crease: np.ndarray, normals: np.ndarray, centres: np.ndarray,
                    occluder_vertices: np.ndarray, occluder_faces: np.ndarray,
                    occluder_sign: int, K: np.ndarray, K_zbuf: np.ndarray, zside: int,
                    raster_from_image: np.ndarray, step_px: float, depth_tolerance: float,
                    closeness: np.ndarray, gradient: np.ndarray, chance: np.ndarray,
                    p_contour: float, p_crease: float, norm_points: float,
                    descriptor: float, fit_power: float, region_power: float) -> float:
    """pipeline.estimate.scoring.edge_scorer's score of a pose (4, 4) with the evidence
    score: logistic(edge evidence) x (soft IoU x descriptor) ** fit_power x region **
    region_power, 0 where no edge point is seen. The silhouette: fit_vertices (V, 3),
    fit_faces (F, 3) drawn at side px through K_fit, front_sign fit_sign (as fill_mesh's),
    against prob_map (c, c). The region: bins (side, side), band_px, spans (element_spans),
    n_bins. The edges (geometry.edges.MeshEdges' arrays; end_points its ends as (2E, 3)):
    visible over a z-buffer of side zside through K_zbuf = raster_from_image @ K, sampled
    every step_px, against the photo's closeness, gradient and chance (H, W) as
    geometry.edges.edge_evidence's. descriptor: the descriptor fit, from Python."""
    if min_depth(end_points, pose) <= 1e-9:
        return 0.0
    zbuf = np.zeros((zside, zside))
    uv, z = project_vertices(occluder_vertices, K_zbuf, pose)
    z_buffer_mesh(uv, z, occluder_faces, zbuf, occluder_sign)
    uv, direction, _, contour = edge_samples(ends, adjacent, crease, normals, centres, K, pose,
                                             step_px, zbuf, raster_from_image, depth_tolerance)
    if uv.shape[0] == 0:
        return 0.0
    llr = evidence_sum(uv, direction, contour, closeness, gradient, chance, p_contour,
                       p_crease) / norm_points
    agreement = 0.5 * (1.0 + math.tanh(0.5 * llr))
    mask = silhouette_of(pose, fit_vertices, fit_faces, fit_sign, K_fit, side)
    fit = soft_iou_of(block_means(mask, prob_map.shape[0]), prob_map) * descriptor
    region = rim_agreement(bins, mask, band_px, spans, n_bins, 0.0)
    return agreement * fit ** fit_power * region ** region_power


@njit(cache=True, nogil=True)
def silhouette_of(pose: np.ndarray, vertices: np.ndarray, faces: np.ndarray, front_sign: int,
                  K: np.ndarray, side: int) -> np.ndarray:
    """geometry.silhouette.silhouette_raster's mask (side, side) uint8 of a mesh (V, 3),
    (F, 3) at a pose (4, 4) through K (3, 3) of the raster, front_sign as fill_mesh's."""
    mask = np.zeros((side, side), np.uint8)
    if min_depth(vertices, pose) > 0:
        uv, z = project_vertices(vertices, K, pose)
        fill_mesh(uv, z, faces, mask, 0.5, front_sign)
    return mask


@njit(cache=True, nogil=True)
def silhouette_iou(pose: np.ndarray, vertices: np.ndarray, faces: np.ndarray, front_sign: int,
                   K: np.ndarray, side: int, prob_map: np.ndarray) -> float:
    """pipeline.estimate.scoring.silhouette_fit compiled: the soft IoU of the silhouette
    (silhouette_of) on the cells of prob_map (c, c) with it."""
    mask = silhouette_of(pose, vertices, faces, front_sign, K, side)
    return soft_iou_of(block_means(mask, prob_map.shape[0]), prob_map)
