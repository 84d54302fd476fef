"""Compiled loops over triangles and rasters (numba): the silhouettes and z-buffers that the
pose search draws some thousand times a photo (the edges' loops are geometry.edge_kernels,
the region statistics' geometry.region_kernels). A triangle of a coarse outline covers a
few pixels of a 128 px raster, so per-triangle work in numpy or one OpenCV call per
triangle costs more in overhead than in arithmetic; a compiled loop over each triangle's box
costs microseconds.

Pixel centres lie at integer coordinates (OpenCV's convention). The kernels are compiled at
their first call (and cached beside this file where it is writable), not at import.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# How far outside a face a pixel centre may lie and still be marked by a silhouette, px:
# enough that a centre on an edge two faces share is marked (no crack along it), far less
# than the half pixel that would grow every silhouette by half a pixel of its raster (one
# pixel of a 256 px crop at the fits' 128 px), which biased the fits, placements and region
# agreement towards smaller, that is farther, poses (docs/method.md).
SILHOUETTE_GROW_PX = 1e-6


@njit(cache=True, nogil=True)
def _span(lo: float, hi: float, n: int) -> tuple[int, int]:
    """The pixel indices first..last (clipped to 0..n-1) whose centres lie in [lo, hi];
    first > last where none does (or either bound is not finite)."""
    # `&`, not `and`: numba compiles a chain of `and` into branches that cost more than
    # the rest of a face's work.
    if not (math.isfinite(lo) & math.isfinite(hi)):
        return 1, 0
    return int(np.ceil(max(lo, 0.0))), int(np.floor(min(hi, n - 1.0)))


@njit(cache=True, nogil=True)
def fill_mesh(uv: np.ndarray, z: np.ndarray, faces: np.ndarray, mask: np.ndarray,
              grow: float, front_sign: int = 0) -> None:
    """Marks in mask (H, W) uint8 every pixel whose centre lies less than `grow` px outside
    a face (F, 3) of the mesh with image points uv (V, 2) (inside, or nearer than grow to it
    along the normal of each of its edges), skipping faces with a corner of camera depth z
    (V,) at or below 1e-9: grow 0.5 marks about the pixels that the face touches, as
    OpenCV's filled polygons do. Degenerate faces mark their corners. front_sign -1 or 1
    draws only the faces whose signed image area has that sign (the front faces of a closed
    mesh, whose silhouette they alone cover; geometry.silhouette.mesh_winding), 0 all.
    Returns the rows y0..y1 and columns x0..x1 (y0, y1, x0, x1) that bound the pixels it
    marked (y0 > y1 where none): the region agreement's window without a scan of the mask."""
    h, w = mask.shape
    y_lo, y_hi, x_lo, x_hi = h, -1, w, -1
    for f in range(faces.shape[0]):
        seen, ax, ay, bx, by, cx, cy = _corners(uv, z, faces, f)
        if not seen:
            continue
        area2 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        if area2 * front_sign < -1e-12:  # a back face of a closed mesh
            continue
        x0, x1 = _span(min(ax, bx, cx) - grow, max(ax, bx, cx) + grow, w)
        y0, y1 = _span(min(ay, by, cy) - grow, max(ay, by, cy) + grow, h)
        if (x0 > x1) | (y0 > y1):
            continue
        if abs(area2) <= 1e-12:
            for px, py in ((ax, ay), (bx, by), (cx, cy)):
                u, v = round(px), round(py)
                if (u >= 0) & (u < w) & (v >= 0) & (v < h):
                    mask[v, u] = 1
                    y_lo, y_hi, x_lo, x_hi = min(y_lo, v), max(y_hi, v), min(x_lo, u), max(x_hi, u)
            continue
        if area2 < 0:  # inside is then where every edge's distance is positive
            bx, by, cx, cy = cx, cy, bx, by
        # Per edge p -> q: its distance + grow, length x (c + a y - k x), is positive
        # inside; strictly nearer than grow (a pixel centre exactly grow outside is not
        # marked). Linear along a row, so the pixels within `grow` of the face form one
        # span per row, its ends solved for rather than tested: x = base + slope y at each
        # edge that bounds it (k != 0), whose two divisions are the face's, not the row's.
        k0, a0, c0, slope0, base0 = _edge_line(bx, by, cx, cy, grow - 1e-9)
        k1, a1, c1, slope1, base1 = _edge_line(cx, cy, ax, ay, grow - 1e-9)
        k2, a2, c2, slope2, base2 = _edge_line(ax, ay, bx, by, grow - 1e-9)
        for y in range(y0, y1 + 1):
            lo, hi = _cut(float(x0), float(x1), k0, a0, c0, slope0, base0, y)
            lo, hi = _cut(lo, hi, k1, a1, c1, slope1, base1, y)
            lo, hi = _cut(lo, hi, k2, a2, c2, slope2, base2, y)
            first, last = math.ceil(lo), math.floor(hi)
            if first <= last:
                for x in range(first, last + 1):  # a few pixels: faster than a slice
                    mask[y, x] = 1
                y_lo, y_hi = min(y_lo, y), max(y_hi, y)
                x_lo, x_hi = min(x_lo, first), max(x_hi, last)
    return y_lo, y_hi, x_lo, x_hi


@njit(cache=True, nogil=True, inline="always")
def _corners(uv: np.ndarray, z: np.ndarray, faces: np.ndarray, f: int):
    """(seen, ax, ay, bx, by, cx, cy): face f's image corners, and whether all three lie in
    front of the camera (z > 1e-9)."""
    i, j, k = faces[f, 0], faces[f, 1], faces[f, 2]
    seen = min(z[i], z[j], z[k]) > 1e-9  # (`and` would branch; see _span)
    return seen, uv[i, 0], uv[i, 1], uv[j, 0], uv[j, 1], uv[k, 0], uv[k, 1]


@njit(cache=True, nogil=True, inline="always")
def _edge_line(px: float, py: float, qx: float, qy: float, grow: float):
    """(k, a, c, slope, base) of the edge p -> q: its signed distance plus grow is
    (c + a y - k x) / length, k 0 where the edge is level (|k| / length <= 1e-12); where k
    is not 0, that is 0 at x = base + slope y."""
    k, a = qy - py, qx - px
    length = max(math.sqrt(k * k + a * a), 1e-12)
    if abs(k) <= 1e-12 * length:
        k = 0.0
    c = (k * px - a * py) + grow * length
    if k == 0.0:
        return k, a, c, 0.0, 0.0
    inverse = 1.0 / k
    return k, a, c, a * inverse, c * inverse


@njit(cache=True, nogil=True, inline="always")
def _cut(lo: float, hi: float, k: float, a: float, c: float, slope: float, base: float,
         y: int) -> tuple[float, float]:
    """[lo, hi] cut to where c + a y - k x >= 0 along row y (_edge_line's; empty: hi <
    lo)."""
    if k > 0.0:
        return lo, min(hi, base + slope * y)
    if k < 0.0:
        return max(lo, base + slope * y), hi
    return (lo, hi) if c + a * y >= 0.0 else (lo, lo - 1.0)


@njit(cache=True, nogil=True)
def z_buffer_mesh(uv: np.ndarray, z: np.ndarray, faces: np.ndarray, depth: np.ndarray,
                  front_sign: int = 0) -> None:
    """The nearest z-depth of the faces (F, 3) of a mesh with image points uv (V, 2) and
    camera depths z (V,) into depth (H, W), 0 where none is seen, skipping faces with a
    corner at or below z 1e-9: a pixel is covered where its centre lies inside a face
    (edges included), its depth interpolated as 1 / z is (linear in the image for a plane).
    Depths already in `depth` (non-zero) compete. front_sign as fill_mesh's: the back faces
    of a closed mesh lie behind its front faces."""
    h, w = depth.shape
    for f in range(faces.shape[0]):
        seen, ax, ay, bx, by, cx, cy = _corners(uv, z, faces, f)
        area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        if not seen:
            continue
        if (abs(area) <= 1e-12) | (area * front_sign < 0):
            continue
        x0, x1 = _span(min(ax, bx, cx), max(ax, bx, cx), w)
        y0, y1 = _span(min(ay, by, cy), max(ay, by, cy), h)
        if (x0 > x1) | (y0 > y1):  # no pixel centre in its box: most faces of a coarse raster
            continue
        iz0, iz1, iz2 = 1.0 / z[faces[f, 0]], 1.0 / z[faces[f, 1]], 1.0 / z[faces[f, 2]]
        for y in range(y0, y1 + 1):
            for x in range(x0, x1 + 1):
                w0 = ((bx - x) * (cy - y) - (by - y) * (cx - x)) / area
                w1 = ((cx - x) * (ay - y) - (cy - y) * (ax - x)) / area
                w2 = 1.0 - w0 - w1
                if min(w0, w1, w2) >= -1e-9:
                    zz = 1.0 / (w0 * iz0 + w1 * iz1 + w2 * iz2)
                    old = depth[y, x]
                    if (old == 0.0) | (zz < old):
                        depth[y, x] = zz


@njit(cache=True, nogil=True)
def project_vertices(vertices: np.ndarray, K: np.ndarray, cam_from_obj: np.ndarray):
    """(uv (V, 2) pixels, z (V,)) of vertices (V, 3) at a pose (4, 4) through K (3, 3); uv
    is 0 where z <= 1e-9 (behind the camera)."""
    n = vertices.shape[0]
    uv = np.zeros((n, 2))
    z = np.empty(n)
    for i in range(n):
        x, y, zi = transform_point(cam_from_obj, vertices[i, 0], vertices[i, 1], vertices[i, 2])
        z[i] = zi
        if zi > 1e-9:
            uv[i, 0], uv[i, 1] = pixel_of(K, x, y, zi)
    return uv, z


@njit(cache=True, nogil=True, inline="always")
def transform_point(pose: np.ndarray, x: float, y: float, z: float) -> tuple[float, float, float]:
    """pose (4, 4) applied to the point (x, y, z)."""
    return (pose[0, 0] * x + pose[0, 1] * y + pose[0, 2] * z + pose[0, 3],
            pose[1, 0] * x + pose[1, 1] * y + pose[1, 2] * z + pose[1, 3],
            pose[2, 0] * x + pose[2, 1] * y + pose[2, 2] * z + pose[2, 3])


@njit(cache=True, nogil=True, inline="always")
def pixel_of(K: np.ndarray, x: float, y: float, z: float) -> tuple[float, float]:
    """The pixel (u, v) of the camera point (x, y, z) through K (3, 3)."""
    w = K[2, 0] * x + K[2, 1] * y + K[2, 2] * z
    return ((K[0, 0] * x + K[0, 1] * y + K[0, 2] * z) / w,
            (K[1, 0] * x + K[1, 1] * y + K[1, 2] * z) / w)


@njit(cache=True, nogil=True)
def min_depth(points: np.ndarray, cam_from_obj: np.ndarray) -> float:
    """The least camera z of points (N, 3), object frame, at a pose (4, 4); inf for none."""
    least = np.inf
    for i in range(points.shape[0]):
        z = (cam_from_obj[2, 0] * points[i, 0] + cam_from_obj[2, 1] * points[i, 1]
             + cam_from_obj[2, 2] * points[i, 2] + cam_from_obj[2, 3])
        least = min(least, z)
    return least


@njit(cache=True, nogil=True)
def in_front(points: np.ndarray, sphere: np.ndarray, cam_from_obj: np.ndarray,
             near: float) -> bool:
    """min_depth(points (N, 3), cam_from_obj (4, 4)) > near, told without the points where
    their bounding sphere (4,) (centre, radius: bounding_sphere) lies beyond near with room
    to spare: a search's poses are all in front, and the points are thousands."""
    row = cam_from_obj[2]
    centre_z = row[0] * sphere[0] + row[1] * sphere[1] + row[2] * sphere[2] + row[3]
    # A point's z is at least the centre's less radius x |row| (Cauchy-Schwarz); the margin
    # is far above the rounding of either sum.
    reach = sphere[3] * math.sqrt(row[0] ** 2 + row[1] ** 2 + row[2] ** 2)
    margin = 1e-9 * (abs(centre_z) + reach + abs(row[3]) + 1.0)
    if centre_z - reach - margin > near:
        return True
    return min_depth(points, cam_from_obj) > near


def bounding_sphere(points: np.ndarray) -> np.ndarray:
    """(4,) float64 a sphere holding every point (N, 3): its bounding box's centre and the
    farthest point's distance from it (in_front's); radius inf for none."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        return np.array([0.0, 0.0, 0.0, np.inf])
    centre = (points.min(axis=0) + points.max(axis=0)) / 2
    return np.append(centre, np.sqrt(((points - centre) ** 2).sum(axis=1).max()))


@njit(cache=True, nogil=True)
def block_means(mask: np.ndarray, cells: int) -> np.ndarray:
    """(cells, cells) the mean of each k x k block of mask (S, S) bool, S = k x cells."""
    return block_means_in_box(mask, cells, 0, mask.shape[0] - 1, 0, mask.shape[1] - 1)


@njit(cache=True, nogil=True)
def block_means_in_box(mask: np.ndarray, cells: int, y0: int, y1: int, x0: int,
                       x1: int) -> np.ndarray:
    """block_means of a mask (S, S) whose set pixels lie in rows y0..y1 and columns x0..x1
    (none where y0 > y1): only the blocks that meet that box are counted, the same sums."""
    k = mask.shape[0] // cells
    out = np.zeros((cells, cells))
    if (y0 <= y1) & (x0 <= x1):
        for row in range(y0 // k, y1 // k + 1):
            for y in range(row * k, row * k + k):
                for col in range(x0 // k, x1 // k + 1):
                    count = 0
                    for x in range(col * k, col * k + k):
                        count += mask[y, x]
                    out[row, col] += count
    return out / (k * k)


@njit(cache=True, nogil=True)
def depth_of(pose: np.ndarray, vertices: np.ndarray, faces: np.ndarray, front_sign: int,
             K: np.ndarray, height: int, width: int) -> np.ndarray:
    """geometry.depth_raster.depth_map's z-depth (H, W) of a mesh (V, 3), (F, 3) at a pose
    (4, 4) through K (3, 3), 0 where nothing is seen; front_sign as z_buffer_mesh's."""
    depth = np.zeros((height, width))
    uv, z = project_vertices(vertices, K, pose)
    z_buffer_mesh(uv, z, faces, depth, front_sign)
    return depth


@njit(cache=True, nogil=True)
def silhouette_box_of(pose: np.ndarray, vertices: np.ndarray, faces: np.ndarray,
                      front_sign: int, K: np.ndarray, side: int):
    """(mask (side, side) uint8, box): geometry.silhouette.silhouette_raster's mask of a
    mesh (V, 3), (F, 3) at a pose (4, 4) through K (3, 3) of the raster, front_sign as
    fill_mesh's, and the rows and columns (y0, y1, x0, x1) that bound its set pixels,
    fill_mesh's (y0 > y1 for none)."""
    mask = np.zeros((side, side), np.uint8)
    box = (side, -1, side, -1)
    if min_depth(vertices, pose) > 0:
        uv, z = project_vertices(vertices, K, pose)
        box = fill_mesh(uv, z, faces, mask, SILHOUETTE_GROW_PX, front_sign)
    return mask, box


@njit(cache=True, nogil=True)
def soft_iou_of(a: np.ndarray, b: np.ndarray) -> float:
    """sum(min(a, b)) / sum(max(a, b)) of two maps (c, c); 0 for two empty maps
    (geometry.silhouette.soft_iou)."""
    low, high = 0.0, 0.0
    for r in range(a.shape[0]):
        for c in range(a.shape[1]):
            low += min(a[r, c], b[r, c])
            high += max(a[r, c], b[r, c])
    return low / high if high > 0 else 0.0
