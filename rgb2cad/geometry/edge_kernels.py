"""Compiled loops (numba) over a model's edge points and its keypoints: the scores that the
pose search evaluates some thousand times a photo (the triangles' loops are
geometry.raster_kernels, the edge templates' geometry.template_kernels). Compiled at their
first call, cached where writable.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rgb2cad.geometry.raster_kernels import depth_of, in_front, pixel_of, transform_point


@njit(cache=True, nogil=True)
def edge_samples(ends: np.ndarray, adjacent: np.ndarray, crease: np.ndarray,
                 normals: np.ndarray, centres: np.ndarray, K: np.ndarray,
                 cam_from_obj: np.ndarray, step_px: float, zbuf: np.ndarray,
                 raster_from_image: np.ndarray, depth_tolerance: float):
    """The visible points of a model's contour and crease edges at a pose, every step_px
    (geometry.edges.visible_edge_samples, which documents the rule): edges ends (E, 2, 3),
    adjacent faces (E, 2) (-1: none), crease (E,) bool, face normals and centres (3, F),
    one row a coordinate, object frame; zbuf (h, w) the occluder's z-depth through
    raster_from_image (3, 3) @ K.

    Returns uv (S, 2), unit image directions of their edges (S, 2), camera-frame points
    (S, 3) and whether each lies on the contour (S,) bool."""
    shown, on_contour = _shown_edges(adjacent, crease, normals, centres, cam_from_obj)
    n = shown.shape[0]
    cam = np.empty((n, 2, 3))
    uv = np.empty((n, 2, 2))
    counts = np.empty(n, np.int64)
    for k in range(n):
        e = shown[k]
        for j in range(2):
            cam[k, j, 0], cam[k, j, 1], cam[k, j, 2] = transform_point(
                cam_from_obj, ends[e, j, 0], ends[e, j, 1], ends[e, j, 2])
            uv[k, j, 0], uv[k, j, 1] = pixel_of(K, cam[k, j, 0], cam[k, j, 1], cam[k, j, 2])
        length = math.sqrt((uv[k, 1, 0] - uv[k, 0, 0]) ** 2 + (uv[k, 1, 1] - uv[k, 0, 1]) ** 2)
        counts[k] = max(1, math.ceil(length / step_px))
    total = int(counts.sum())
    out_uv = np.empty((total, 2))
    out_dir = np.empty((total, 2))
    out_points = np.empty((total, 3))
    out_contour = np.empty(total, np.bool_)
    zh, zw = zbuf.shape
    s = 0
    for k in range(n):
        m = counts[k]
        du, dv = uv[k, 1, 0] - uv[k, 0, 0], uv[k, 1, 1] - uv[k, 0, 1]
        norm = max(math.sqrt(du * du + dv * dv), 1e-12)
        du, dv = du / norm, dv / norm
        for i in range(m):
            along = (i + 0.5) / m
            px = cam[k, 0, 0] + along * (cam[k, 1, 0] - cam[k, 0, 0])
            py = cam[k, 0, 1] + along * (cam[k, 1, 1] - cam[k, 0, 1])
            pz = cam[k, 0, 2] + along * (cam[k, 1, 2] - cam[k, 0, 2])
            u, v = pixel_of(K, px, py, pz)
            cu = round(raster_from_image[0, 0] * u + raster_from_image[0, 1] * v
                       + raster_from_image[0, 2])
            cv = round(raster_from_image[1, 0] * u + raster_from_image[1, 1] * v
                       + raster_from_image[1, 2])
            if not ((cu >= 0) & (cu < zw) & (cv >= 0) & (cv < zh)):
                continue
            z_there = zbuf[cv, cu]
            if (z_there != 0.0) & (pz > z_there + depth_tolerance):
                continue
            out_uv[s, 0], out_uv[s, 1] = u, v
            out_dir[s, 0], out_dir[s, 1] = du, dv
            out_points[s, 0], out_points[s, 1], out_points[s, 2] = px, py, pz
            out_contour[s] = on_contour[k]
            s += 1
    return out_uv[:s], out_dir[:s], out_points[:s], out_contour[:s]


@njit(cache=True, nogil=True)
def _shown_edges(adjacent: np.ndarray, crease: np.ndarray, normals: np.ndarray,
                 centres: np.ndarray, cam_from_obj: np.ndarray):
    """(indices (n,), on the contour (n,) bool) of the edges that show at a pose: contours
    (between a face towards the camera and one away, or on the border of one towards it)
    and creases with a face towards it; edge_samples' arguments. Gathered first, a few
    hundred of some thousand, so that their points then lie together in memory."""
    # A face looks towards the camera where (R n) . (R c + t) < 0, which is n . (c + R^T t)
    # in the object's frame: R^T t once, then three products a face.
    qx, qy, qz = 0.0, 0.0, 0.0
    for r in range(3):
        qx += cam_from_obj[r, 0] * cam_from_obj[r, 3]
        qy += cam_from_obj[r, 1] * cam_from_obj[r, 3]
        qz += cam_from_obj[r, 2] * cam_from_obj[r, 3]
    # One row a coordinate: the faces' loop then runs in vector registers (12 against 25 us
    # for 5000 faces), each face's sum as before.
    if (normals.shape[0] != 3) | (centres.shape[0] != 3) | (centres.shape[1] != normals.shape[1]):
        # The loops check no index: faces (F, 3) would be read past their end.
        raise ValueError("edge kernels: face normals and centres must be (3, F)")
    nx, ny, nz, cx, cy, cz = normals[0], normals[1], normals[2], centres[0], centres[1], centres[2]
    n_faces = nx.shape[0]
    towards = np.empty(n_faces, np.bool_)
    for f in range(n_faces):
        towards[f] = (nx[f] * (cx[f] + qx) + ny[f] * (cy[f] + qy) + nz[f] * (cz[f] + qz)) < 0.0
    n_edges = adjacent.shape[0]
    shown = np.empty(n_edges, np.int64)
    on_contour = np.empty(n_edges, np.bool_)
    n = 0
    for e in range(n_edges):
        first, second = adjacent[e, 0], adjacent[e, 1]
        fa = towards[first]
        fb = towards[second] if second >= 0 else False
        contour = fa != fb
        # Written always and kept by the count, without a branch, which cost more than the
        # writes (7500 edges: 25 against 15 us). Bitwise, not `and` / `or`, for the same reason.
        shown[n], on_contour[n] = e, contour
        n += contour | (crease[e] & (fa | fb))
    return shown[:n], on_contour[:n]


@njit(cache=True, nogil=True)
def projected_similarity(xyz: np.ndarray, cam_from_obj: np.ndarray, K: np.ndarray,
                         stride: float, h: int, w: int, cells: np.ndarray,
                         descriptors: np.ndarray, similarity: np.ndarray) -> float:
    """The sum over points xyz (N, 3), object frame, of similarity[cell, i] (h * w, N) at
    the cell (row * w + col, cells of `stride` px) each projects into at a pose; points
    behind the camera or off the grid add 0. An entry that is NaN is computed first, the
    product of the cell's descriptor cells[cell] (h * w, D) with descriptors[i] (N, D), and
    kept: a photo's searches ask for a few thousand of the entries, not for all of them.
    Threads that fill the same entry at once write the same value."""
    total = 0.0
    for i in range(xyz.shape[0]):
        x, y, z = transform_point(cam_from_obj, xyz[i, 0], xyz[i, 1], xyz[i, 2])
        if z <= 0.0:
            continue
        u, v = pixel_of(K, x, y, z)
        if not (math.isfinite(u) & math.isfinite(v)):
            continue
        col, row = math.floor(u / stride), math.floor(v / stride)
        if (col >= 0) & (col < w) & (row >= 0) & (row < h):
            cell = row * w + col
            value = similarity[cell, i]
            if math.isnan(value):
                value = _dot(cells[cell], descriptors[i])
                similarity[cell, i] = value
            total += value
    return total


@njit(cache=True, nogil=True, inline="always")
def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """a . b of two vectors (D,), summed in float64 in four interleaved partial sums (the
    loop then runs four products at once)."""
    s0, s1, s2, s3 = 0.0, 0.0, 0.0, 0.0
    n = a.shape[0] - a.shape[0] % 4
    for k in range(0, n, 4):
        s0 += np.float64(a[k]) * np.float64(b[k])
        s1 += np.float64(a[k + 1]) * np.float64(b[k + 1])
        s2 += np.float64(a[k + 2]) * np.float64(b[k + 2])
        s3 += np.float64(a[k + 3]) * np.float64(b[k + 3])
    for k in range(n, a.shape[0]):
        s0 += np.float64(a[k]) * np.float64(b[k])
    return (s0 + s1) + (s2 + s3)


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
        if (u >= 0) & (u < w) & (v >= 0) & (v < h):
            cos = -direction[i, 1] * gradient[v, u, 0] + direction[i, 0] * gradient[v, u, 1]
            agree = closeness[v, u] * abs(cos)
            c = chance[v, u]
        c = min(max(c, 0.02), 0.8)
        p = p_contour if contour[i] else p_crease
        total += agree * math.log(p / c) + (1.0 - agree) * math.log((1.0 - p) / (1.0 - c))
    return total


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


@njit(cache=True, nogil=True)
def refine_pose(points: np.ndarray, pixels: np.ndarray, K: np.ndarray,
                cam_from_obj: np.ndarray, iterations: int = 10) -> np.ndarray:
    """cam_from_obj (4, 4) refined so that object points (N, 3) project onto pixels (N, 2)
    through K (3, 3): Gauss-Newton on the squared reprojection error over a turn about the
    camera's axes and a shift, each step halved until the error falls (at most 5 times), at
    most `iterations` steps, stopping once a step moves a point by under 1e-6 px. The least
    squares of OpenCV's solvePnPRefineLM, without its per-call overhead; edge ICP calls it
    some hundred times a photo."""
    pose = cam_from_obj.copy()
    error = _reprojection_error(points, pixels, K, pose)
    for _ in range(iterations):
        normal = np.zeros((6, 6))
        gradient = np.zeros(6)
        jac = np.zeros((2, 6))
        for i in range(points.shape[0]):
            x, y, z = transform_point(pose, points[i, 0], points[i, 1], points[i, 2])
            q0 = K[0, 0] * x + K[0, 1] * y + K[0, 2] * z
            q1 = K[1, 0] * x + K[1, 1] * y + K[1, 2] * z
            q2 = K[2, 0] * x + K[2, 1] * y + K[2, 2] * z
            if q2 <= 1e-12:
                continue
            rx, ry = q0 / q2 - pixels[i, 0], q1 / q2 - pixels[i, 1]
            # d(u, v)/d(camera point), then the point's motion: a turn w moves it by w x p'
            # (p' the point less the translation), a shift d by d.
            for a in range(3):
                jac[0, 3 + a] = (K[0, a] * q2 - K[2, a] * q0) / (q2 * q2)
                jac[1, 3 + a] = (K[1, a] * q2 - K[2, a] * q1) / (q2 * q2)
            px, py, pz = x - pose[0, 3], y - pose[1, 3], z - pose[2, 3]
            for row in range(2):
                gx, gy, gz = jac[row, 3], jac[row, 4], jac[row, 5]
                jac[row, 0] = gz * py - gy * pz
                jac[row, 1] = gx * pz - gz * px
                jac[row, 2] = gy * px - gx * py
            for a in range(6):
                gradient[a] += jac[0, a] * rx + jac[1, a] * ry
                for b in range(a, 6):  # the upper half: the lower is its mirror
                    normal[a, b] += jac[0, a] * jac[0, b] + jac[1, a] * jac[1, b]
        for a in range(6):
            for b in range(a):  # (products commute exactly: the same sums as summed)
                normal[a, b] = normal[b, a]
            normal[a, a] += 1e-9 * (1.0 + normal[a, a])
        step = -np.linalg.solve(normal, gradient)
        for _halving in range(6):
            moved = _moved(pose, step)
            moved_error = _reprojection_error(points, pixels, K, moved)
            if moved_error <= error:
                break
            step = 0.5 * step
        if moved_error > error:
            break
        shift = math.sqrt(max(error - moved_error, 0.0) / max(points.shape[0], 1))
        pose, error = moved, moved_error
        if shift < 1e-6:
            break
    return pose


@njit(cache=True, nogil=True)
def _moved(pose: np.ndarray, step: np.ndarray) -> np.ndarray:
    """pose (4, 4) turned by the rotation vector step[:3] (camera frame, about its origin)
    and shifted by step[3:]."""
    wx, wy, wz = step[0], step[1], step[2]
    angle = math.sqrt(wx * wx + wy * wy + wz * wz)
    turn = np.eye(3)
    if angle > 1e-15:
        kx, ky, kz = wx / angle, wy / angle, wz / angle
        c, s = math.cos(angle), math.sin(angle)
        v = 1.0 - c
        turn[0, 0], turn[0, 1], turn[0, 2] = (c + kx * kx * v, kx * ky * v - kz * s,
                                              kx * kz * v + ky * s)
        turn[1, 0], turn[1, 1], turn[1, 2] = (ky * kx * v + kz * s, c + ky * ky * v,
                                              ky * kz * v - kx * s)
        turn[2, 0], turn[2, 1], turn[2, 2] = (kz * kx * v - ky * s, kz * ky * v + kx * s,
                                              c + kz * kz * v)
    out = np.eye(4)
    for r in range(3):
        for c in range(3):
            out[r, c] = turn[r, 0] * pose[0, c] + turn[r, 1] * pose[1, c] + turn[r, 2] * pose[2, c]
        out[r, 3] = pose[r, 3] + step[3 + r]
    return out


@njit(cache=True, nogil=True)
def _reprojection_error(points: np.ndarray, pixels: np.ndarray, K: np.ndarray,
                        pose: np.ndarray) -> float:
    """The sum of squared reprojection errors, px^2, of points (N, 3) at pixels (N, 2); inf
    where a point lies behind the camera."""
    total = 0.0
    for i in range(points.shape[0]):
        x, y, z = transform_point(pose, points[i, 0], points[i, 1], points[i, 2])
        if z <= 1e-12:
            return np.inf
        u, v = pixel_of(K, x, y, z)
        total += (u - pixels[i, 0]) ** 2 + (v - pixels[i, 1]) ** 2
    return total


@njit(cache=True, nogil=True)
def edge_icp(distance: np.ndarray, gradient: np.ndarray, nearest: np.ndarray,
             ends: np.ndarray, ends_sphere: np.ndarray, adjacent: np.ndarray,
             crease: np.ndarray, normals: np.ndarray, centres: np.ndarray,
             occluder_vertices: np.ndarray, occluder_faces: np.ndarray,
             occluder_sign: int, K: np.ndarray, K_zbuf: np.ndarray, zside: int,
             raster_from_image: np.ndarray, step_px: float, depth_tolerance: float,
             cam_from_obj: np.ndarray, iterations: int, start_px: float, end_px: float,
             min_cos: float) -> np.ndarray:
    """geometry.edges.align_edges (which documents the rule) as one compiled call: the
    photo's edge field (distance (H, W), gradient and nearest (H, W, 2)), the model's edges
    and occluder as edge_samples and depth_of take them (K_zbuf = raster_from_image @ K of
    the zside px z-buffer). Returns the aligned cam_from_obj (4, 4)."""
    h, w = distance.shape
    pose = cam_from_obj.copy()
    end_points = ends.reshape(-1, 3)
    for k in range(iterations):
        radius = start_px * (end_px / start_px) ** (k / max(iterations - 1, 1))
        if not in_front(end_points, ends_sphere, pose, 1e-9):
            break
        zbuf = depth_of(pose, occluder_vertices, occluder_faces, occluder_sign, K_zbuf, zside,
                        zside)
        uv, direction, points, _ = edge_samples(ends, adjacent, crease, normals, centres, K,
                                                pose, step_px, zbuf, raster_from_image,
                                                depth_tolerance)
        obj = np.empty((uv.shape[0], 3))
        target = np.empty((uv.shape[0], 2))
        kept = 0
        for s in range(uv.shape[0]):
            px, py = round(uv[s, 0]), round(uv[s, 1])
            if not ((px >= 0) & (px < w) & (py >= 0) & (py < h)):
                continue
            nx, ny = -direction[s, 1], direction[s, 0]
            facing = abs(gradient[py, px, 0] * nx + gradient[py, px, 1] * ny)
            if not ((distance[py, px] <= radius) & (facing >= min_cos)):
                continue
            # Onto the photo edge's line along the model edge's normal (no sliding along it).
            offset = (nearest[py, px, 0] - uv[s, 0]) * nx + (nearest[py, px, 1] - uv[s, 1]) * ny
            target[kept, 0], target[kept, 1] = uv[s, 0] + offset * nx, uv[s, 1] + offset * ny
            for c in range(3):  # camera -> object frame: R^T (p - t)
                obj[kept, c] = ((points[s, 0] - pose[0, 3]) * pose[0, c]
                                + (points[s, 1] - pose[1, 3]) * pose[1, c]
                                + (points[s, 2] - pose[2, 3]) * pose[2, c])
            kept += 1
        if kept < 6:
            break
        new = refine_pose(obj[:kept], target[:kept], K, pose)
        if not (np.isfinite(new).all() & (new[2, 3] > 0)):
            break
        pose = new
    return pose
