"""Compiled loops (numba) over a model's edge points, its edge templates and its keypoints:
the scores that the pose search evaluates some thousand times a photo (the triangles'
loops are geometry.raster_kernels). Compiled at their first call, cached where writable.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rgb2cad.geometry.raster_kernels import pixel_of, transform_point


@njit(cache=True, nogil=True)
def edge_samples(ends: np.ndarray, adjacent: np.ndarray, crease: np.ndarray,
                 normals: np.ndarray, centres: np.ndarray, K: np.ndarray,
                 cam_from_obj: np.ndarray, step_px: float, zbuf: np.ndarray,
                 raster_from_image: np.ndarray, depth_tolerance: float):
    """The visible points of a model's contour and crease edges at a pose, every step_px
    (geometry.edges.visible_edge_samples, which documents the rule): edges ends (E, 2, 3),
    adjacent faces (E, 2) (-1: none), crease (E,) bool, face normals and centres (F, 3),
    object frame; zbuf (h, w) the occluder's z-depth through raster_from_image (3, 3) @ K.

    Returns uv (S, 2), unit image directions of their edges (S, 2), camera-frame points
    (S, 3) and whether each lies on the contour (S,) bool."""
    R = cam_from_obj[:3, :3]
    t = cam_from_obj[:3, 3]
    n_faces = normals.shape[0]
    towards = np.empty(n_faces, np.bool_)
    for f in range(n_faces):
        dot = 0.0
        for r in range(3):
            nr = R[r, 0] * normals[f, 0] + R[r, 1] * normals[f, 1] + R[r, 2] * normals[f, 2]
            cr = (R[r, 0] * centres[f, 0] + R[r, 1] * centres[f, 1] + R[r, 2] * centres[f, 2]
                  + t[r])
            dot += nr * cr
        towards[f] = dot < 0.0
    n_edges = ends.shape[0]
    cam = np.empty((n_edges, 2, 3))
    uv = np.empty((n_edges, 2, 2))
    counts = np.zeros(n_edges, np.int64)
    contour = np.zeros(n_edges, np.bool_)
    for e in range(n_edges):
        first, second = adjacent[e, 0], adjacent[e, 1]
        fa = towards[first]
        fb = towards[second] if second >= 0 else False
        contour[e] = fa != fb
        if not (contour[e] or (crease[e] and (fa or fb))):
            continue
        for j in range(2):
            cam[e, j, 0], cam[e, j, 1], cam[e, j, 2] = transform_point(
                cam_from_obj, ends[e, j, 0], ends[e, j, 1], ends[e, j, 2])
            uv[e, j, 0], uv[e, j, 1] = pixel_of(K, cam[e, j, 0], cam[e, j, 1], cam[e, j, 2])
        length = math.sqrt((uv[e, 1, 0] - uv[e, 0, 0]) ** 2 + (uv[e, 1, 1] - uv[e, 0, 1]) ** 2)
        counts[e] = max(1, math.ceil(length / step_px))
    total = int(counts.sum())
    out_uv = np.empty((total, 2))
    out_dir = np.empty((total, 2))
    out_points = np.empty((total, 3))
    out_contour = np.empty(total, np.bool_)
    zh, zw = zbuf.shape
    s = 0
    for e in range(n_edges):
        n = counts[e]
        if n == 0:
            continue
        du, dv = uv[e, 1, 0] - uv[e, 0, 0], uv[e, 1, 1] - uv[e, 0, 1]
        norm = max(math.sqrt(du * du + dv * dv), 1e-12)
        du, dv = du / norm, dv / norm
        for i in range(n):
            along = (i + 0.5) / n
            px = cam[e, 0, 0] + along * (cam[e, 1, 0] - cam[e, 0, 0])
            py = cam[e, 0, 1] + along * (cam[e, 1, 1] - cam[e, 0, 1])
            pz = cam[e, 0, 2] + along * (cam[e, 1, 2] - cam[e, 0, 2])
            u, v = pixel_of(K, px, py, pz)
            cu = round(raster_from_image[0, 0] * u + raster_from_image[0, 1] * v
                       + raster_from_image[0, 2])
            cv = round(raster_from_image[1, 0] * u + raster_from_image[1, 1] * v
                       + raster_from_image[1, 2])
            if not (0 <= cu < zw and 0 <= cv < zh):
                continue
            z_there = zbuf[cv, cu]
            if z_there != 0.0 and pz > z_there + depth_tolerance:
                continue
            out_uv[s, 0], out_uv[s, 1] = u, v
            out_dir[s, 0], out_dir[s, 1] = du, dv
            out_points[s, 0], out_points[s, 1], out_points[s, 2] = px, py, pz
            out_contour[s] = contour[e]
            s += 1
    return out_uv[:s], out_dir[:s], out_points[:s], out_contour[:s]


@njit(cache=True, nogil=True)
def projected_similarity(xyz: np.ndarray, cam_from_obj: np.ndarray, K: np.ndarray,
                         stride: float, h: int, w: int, similarity: np.ndarray) -> float:
    """The sum over points xyz (N, 3), object frame, of similarity[cell, i] (h * w, N) at
    the cell (row * w + col, cells of `stride` px) each projects into at a pose; points
    behind the camera or off the grid add 0."""
    total = 0.0
    for i in range(xyz.shape[0]):
        x, y, z = transform_point(cam_from_obj, xyz[i, 0], xyz[i, 1], xyz[i, 2])
        if z <= 0.0:
            continue
        u, v = pixel_of(K, x, y, z)
        if not (np.isfinite(u) and np.isfinite(v)):
            continue
        col, row = math.floor(u / stride), math.floor(v / stride)
        if 0 <= col < w and 0 <= row < h:
            total += similarity[row * w + col, i]
    return total


@njit(cache=True, nogil=True)
def evidence_sum(uv: np.ndarray, direction: np.ndarray, contour: np.ndarray,
                 closeness: np.ndarray, gradient: np.ndarray, chance: np.ndarray,
                 p_contour: float, p_crease: float) -> float:
    """geometry.edges.edge_log_likelihood_ratio of edge points uv (S, 2) with unit edge
    directions (S, 2) and contour flags (S,) on a photo's edge field (closeness (H, W) =
    exp(-d^2 / 2 tau^2) of the distance to its edges, gradient (H, W, 2)) and chance
    agreement (H, W): each point's agreement is the closeness x |cos| between its edge's
    normal and the gradient at its pixel, and a point off the image agrees 0 with chance
    0.1."""
    h, w = closeness.shape
    total = 0.0
    for i in range(uv.shape[0]):
        u, v = round(uv[i, 0]), round(uv[i, 1])
        agree, c = 0.0, 0.1
        if 0 <= u < w and 0 <= v < h:
            cos = -direction[i, 1] * gradient[v, u, 0] + direction[i, 0] * gradient[v, u, 1]
            agree = closeness[v, u] * abs(cos)
            c = chance[v, u]
        c = min(max(c, 0.02), 0.8)
        p = p_contour if contour[i] else p_crease
        total += agree * math.log(p / c) + (1.0 - agree) * math.log((1.0 - p) / (1.0 - c))
    return total


@njit(cache=True, nogil=True)
def score_templates(points: np.ndarray, normals: np.ndarray, angles: np.ndarray,
                    box: np.ndarray, fx: float, fy: float, closeness: np.ndarray,
                    gradient: np.ndarray):
    """geometry.edge_templates.match_templates' scores (V, R), scales (V, R) and offsets
    (V, R, 2) of the templates' points and normals (V, P, 2) at each roll of angles (R,),
    fitted to box (x0, y0, x1, y1) through focal lengths fx, fy, on a photo's edge field
    (closeness (H, W) = exp(-d^2 / 2 tau^2) of the distance d to its edges, gradient
    (H, W, 2))."""
    n_views, n_points = points.shape[0], points.shape[1]
    h, w = closeness.shape
    scores = np.zeros((n_views, angles.shape[0]))
    scales = np.zeros((n_views, angles.shape[0]))
    offsets = np.zeros((n_views, angles.shape[0], 2))
    x = np.empty(n_points)
    y = np.empty(n_points)
    for r in range(angles.shape[0]):
        c, s = math.cos(angles[r]), math.sin(angles[r])
        for v in range(n_views):
            low_x, high_x, low_y, high_y = np.inf, -np.inf, np.inf, -np.inf
            for i in range(n_points):
                x[i] = c * points[v, i, 0] - s * points[v, i, 1]
                y[i] = s * points[v, i, 0] + c * points[v, i, 1]
                low_x, high_x = min(low_x, x[i]), max(high_x, x[i])
                low_y, high_y = min(low_y, y[i]), max(high_y, y[i])
            scale = max((box[2] - box[0]) / max((high_x - low_x) * fx, 1e-9),
                        (box[3] - box[1]) / max((high_y - low_y) * fy, 1e-9))
            ox = (box[0] + box[2]) / 2 - scale * (low_x + high_x) / 2 * fx
            oy = (box[1] + box[3]) / 2 - scale * (low_y + high_y) / 2 * fy
            total = 0.0
            for i in range(n_points):
                col = round(x[i] * scale * fx + ox)
                row = round(y[i] * scale * fy + oy)
                if 0 <= col < w and 0 <= row < h:
                    gx, gy = gradient[row, col, 0], gradient[row, col, 1]
                    nx, ny = normals[v, i, 0], normals[v, i, 1]
                    cos = c * (gx * nx + gy * ny) + s * (gy * nx - gx * ny)
                    total += closeness[row, col] * abs(cos)
            scores[v, r] = total / n_points
            scales[v, r] = scale
            offsets[v, r, 0], offsets[v, r, 1] = ox, oy
    return scores, scales, offsets


@njit(cache=True, nogil=True)
def nearest_rotation(rotation: np.ndarray, rotations: np.ndarray, allowed: np.ndarray) -> int:
    """The index of the rotation of rotations (N, 3, 3) with allowed (N,) set nearest to
    rotation (3, 3) by geodesic angle (the largest trace of rotation^T R); -1 for none."""
    best, best_trace = -1, -np.inf
    for n in range(rotations.shape[0]):
        if not allowed[n]:
            continue
        trace = 0.0
        for i in range(3):
            for j in range(3):
                trace += rotation[i, j] * rotations[n, i, j]
        if trace > best_trace:
            best, best_trace = n, trace
    return best
