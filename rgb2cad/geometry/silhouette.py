"""The model's silhouette at a pose, on the network's cell grid: pose hypotheses are checked
against the photo branch's keypoint map, which the mask loss teaches to cover the object."""

from __future__ import annotations

import numpy as np

from rgb2cad.geometry.crop import scale_crop_matrix
from rgb2cad.geometry.raster_kernels import (
    SILHOUETTE_GROW_PX,
    block_means,
    block_means_in_box,
    fill_mesh,
    project_vertices,
    silhouette_box_of,
    soft_iou_of,
)

# silhouette_cells' samples across a cell, each way (the placements' too).
CELL_SUPERSAMPLE = 8


def mesh_winding(vertices: np.ndarray, faces: np.ndarray) -> int:
    """1 where a mesh (V, 3), (F, 3) is closed and its faces wind counter-clockwise seen from
    outside (every edge borders two faces that run it in opposite directions, and the
    signed volume is positive), -1 where closed and wound the other way, 0 otherwise (open,
    non-manifold or mixed): the rasters may then draw a closed mesh's front faces only."""
    faces = np.asarray(faces, np.int64)
    if len(faces) == 0:
        return 0
    directed = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    n = int(faces.max()) + 1
    forward = np.sort(directed[:, 0] * n + directed[:, 1])
    backward = np.sort(directed[:, 1] * n + directed[:, 0])
    if (np.diff(forward) == 0).any() or not np.array_equal(forward, backward):
        return 0
    tri = np.asarray(vertices, np.float64)[faces]
    volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()
    return 0 if abs(volume) < 1e-12 else int(np.sign(volume))


def silhouette_mask(vertices: np.ndarray, faces: np.ndarray, K: np.ndarray,
                    cam_from_obj: np.ndarray, height: int, width: int,
                    winding: int = 0) -> np.ndarray:
    """Binary mask (H, W) of a mesh (V, 3), (F, 3) projected at a pose; triangles with a
    vertex behind the camera are dropped. A pixel is marked where its centre lies inside a
    triangle or on its edges (raster_kernels.fill_mesh, SILHOUETTE_GROW_PX): the mask's
    area is the projection's, without the half pixel a side that marking every pixel a
    triangle touches would add. winding (mesh_winding) 1 or -1 draws the front faces of a
    closed mesh only, which cover the same pixels."""
    mask = np.zeros((height, width), np.uint8)
    if len(faces) == 0:
        return mask.astype(bool)
    uv, z = project_vertices(np.ascontiguousarray(vertices, dtype=np.float64),
                             np.ascontiguousarray(K, dtype=np.float64),
                             np.ascontiguousarray(cam_from_obj, dtype=np.float64))
    # Seen from the camera (x right, y down) a front face of a counter-clockwise-wound mesh
    # has a negative signed image area.
    fill_mesh(uv, z, np.ascontiguousarray(faces, dtype=np.int64), mask, SILHOUETTE_GROW_PX,
              -int(winding))
    return mask.astype(bool)


def silhouette_raster(vertices: np.ndarray, faces: np.ndarray, K: np.ndarray,
                      cam_from_obj: np.ndarray, image_size: int, side: int,
                      winding: int = 0) -> np.ndarray:
    """Binary mask (side, side) of the mesh at a pose in the square image of side image_size
    px with intrinsics K (3, 3), drawn at side px (OpenCV pixel centres); all False if a vertex
    lies behind the camera or there is no mesh. The pixels whose centres lie inside the mesh
    (or on its edges: raster_kernels.SILHOUETTE_GROW_PX) are marked, so that a silhouette's
    area is the mesh's, unbiased. winding as silhouette_mask's."""
    return _drawn(vertices, faces, K, cam_from_obj, image_size, side, winding)[0].astype(bool)


def _drawn(vertices: np.ndarray, faces: np.ndarray, K: np.ndarray, cam_from_obj: np.ndarray,
           image_size: int, side: int, winding: int) -> tuple[np.ndarray, tuple]:
    """silhouette_raster's mask (side, side) uint8 and the box (y0, y1, x0, x1) of its set
    pixels (raster_kernels.silhouette_box_of)."""
    raster_from_image = scale_crop_matrix(0.0, 0.0, image_size, side)
    return silhouette_box_of(np.ascontiguousarray(cam_from_obj, dtype=np.float64),
                             np.ascontiguousarray(vertices, dtype=np.float64),
                             np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3),
                             -int(winding), raster_from_image @ K, side)


def cell_coverage(raster: np.ndarray, cells: int) -> np.ndarray:
    """(cells, cells) the fraction of each cell that a mask (S, S), S a multiple of cells,
    covers."""
    return block_means(np.ascontiguousarray(raster, dtype=bool), cells)


def silhouette_cells(vertices: np.ndarray, faces: np.ndarray, K: np.ndarray,
                     cam_from_obj: np.ndarray, image_size: int, cells: int,
                     supersample: int = CELL_SUPERSAMPLE, winding: int = 0) -> np.ndarray:
    """Fraction of each cell that the mesh covers when seen at `cam_from_obj`.

    Args:
        vertices: (P, 3) in the object's frame; faces: (F, 3) vertex indices;
        K: (3, 3) of the square image of side image_size px (OpenCV pixel centres);
        cells: the grid's side (image_size / stride).
    Returns:
        (cells, cells) floats in [0, 1]; all zeros if a vertex lies behind the camera or there
        is no mesh. Each cell is sampled supersample x supersample times (silhouette_raster).
    """
    # The fill's box spares the cells' scan of the whole raster (as the search's scores).
    raster, box = _drawn(vertices, faces, K, cam_from_obj, image_size, cells * supersample,
                         winding)
    return block_means_in_box(raster, cells, *box)


def soft_iou(a: np.ndarray, b: np.ndarray) -> float:
    """sum(min(a, b)) / sum(max(a, b)) of two maps in [0, 1] of one shape; 0 for two empty maps."""
    return float(soft_iou_of(np.atleast_2d(a), np.atleast_2d(b)))


def outside_fraction(vertices: np.ndarray, faces: np.ndarray, K: np.ndarray,
                     cam_from_obj: np.ndarray, height: int, width: int,
                     reach: float = 4.0) -> float:
    """The share of a mesh's (V, 3), (F, 3) silhouette at a pose that lies outside the
    image (H, W) with intrinsics K (3, 3): a truncated photo's measure (0 where the whole
    object is in view, 1 where none of it is). The silhouette is drawn on a canvas grown to
    the projection's box, at most `reach` image sizes on every side; faces with a vertex
    behind the camera are dropped."""
    uv, z = project_vertices(np.ascontiguousarray(vertices, dtype=np.float64),
                             np.ascontiguousarray(K, dtype=np.float64),
                             np.ascontiguousarray(cam_from_obj, dtype=np.float64))
    front = z > 1e-9
    if not front.any():
        return 1.0
    lo, hi = uv[front].min(axis=0), uv[front].max(axis=0)
    left, top = (int(np.clip(np.ceil(-lo[i]), 0, reach * n)) for i, n in ((0, width), (1, height)))
    right = int(np.clip(np.ceil(hi[0] - width + 1), 0, reach * width))
    bottom = int(np.clip(np.ceil(hi[1] - height + 1), 0, reach * height))
    shifted = np.array(K, dtype=np.float64)
    shifted[0, 2] += left
    shifted[1, 2] += top
    canvas = silhouette_mask(vertices, faces, shifted, cam_from_obj, height + top + bottom,
                             width + left + right)
    total = int(canvas.sum())
    if total == 0:
        return 1.0
    inside = int(canvas[top:top + height, left:left + width].sum())
    return 1.0 - inside / total
