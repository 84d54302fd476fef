"""Z-depth of a mesh at a pose, rasterised in numpy: what the depth branch would see of the
model there, without Blender (estimation renders its pose candidates with it)."""

from __future__ import annotations

import numpy as np


def depth_map(vertices: np.ndarray, faces: np.ndarray, K: np.ndarray, cam_from_obj: np.ndarray,
              height: int, width: int) -> np.ndarray:
    """Z-depth (H, W) of a mesh (V, 3), (F, 3) at a pose, 0 where it is not seen.

    A pixel (u, v) is sampled at its centre, the integer coordinates (OpenCV's convention);
    it is covered where its centre lies inside a triangle (edges included), and takes the
    nearest triangle's depth there, interpolated as 1 / z is (linear in the image for a plane).
    Triangles with a vertex behind the camera are dropped. Units are those of the vertices
    and the translation.
    """
    depth = np.zeros((height, width))
    if len(faces) == 0:
        return depth
    points = vertices @ cam_from_obj[:3, :3].T + cam_from_obj[:3, 3]
    tri_points = points[faces]  # (F, 3, 3)
    front = (tri_points[:, :, 2] > 1e-9).all(axis=1)
    tri_points = tri_points[front]
    uvw = tri_points @ K.T
    uv = uvw[..., :2] / uvw[..., 2:]  # (F, 3, 2)
    inv_z = 1.0 / tri_points[..., 2]  # (F, 3)
    a, b, c = uv[:, 0], uv[:, 1], uv[:, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    lo = np.ceil(uv.min(axis=1)).astype(np.int64)
    hi = np.floor(uv.max(axis=1)).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [width - 1, height - 1])
    keep = (np.abs(area) > 1e-12) & (hi >= lo).all(axis=1)
    if not keep.any():
        return depth
    a, b, c, area, inv_z, lo, hi = a[keep], b[keep], c[keep], area[keep], inv_z[keep], \
        lo[keep], hi[keep]
    # Every pixel of every triangle's bounding box, as (triangle, u, v) rows.
    box_w, box_h = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    counts = box_w * box_h
    tri = np.repeat(np.arange(len(counts)), counts)
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    u = lo[tri, 0] + local % box_w[tri]
    v = lo[tri, 1] + local // box_w[tri]
    # Barycentric weights from the edge functions; a pixel is inside when all share a sign.
    w0 = ((b[tri, 0] - u) * (c[tri, 1] - v) - (b[tri, 1] - v) * (c[tri, 0] - u)) / area[tri]
    w1 = ((c[tri, 0] - u) * (a[tri, 1] - v) - (c[tri, 1] - v) * (a[tri, 0] - u)) / area[tri]
    w2 = 1.0 - w0 - w1
    eps = -1e-9
    inside = (w0 >= eps) & (w1 >= eps) & (w2 >= eps)
    tri, u, v = tri[inside], u[inside], v[inside]
    z = 1.0 / (w0[inside] * inv_z[tri, 0] + w1[inside] * inv_z[tri, 1]
               + w2[inside] * inv_z[tri, 2])
    pixel = v * width + u
    # The nearest sample of each pixel: sort by pixel, then by depth, keep each pixel's first.
    order = np.lexsort((z, pixel))
    pixel, z = pixel[order], z[order]
    first = np.ones(len(pixel), bool)
    first[1:] = pixel[1:] != pixel[:-1]
    depth.reshape(-1)[pixel[first]] = z[first]
    return depth
