"""The model's silhouette at a pose, on the network's cell grid: pose hypotheses are checked
against the photo branch's keypoint map, which the mask loss teaches to cover the object."""

from __future__ import annotations

import cv2
import numpy as np

from rgb2cad.geometry.crop import scale_crop_matrix

_SUBPIXEL_BITS = 4  # cv2.fillPoly's fixed-point shift


def silhouette_mask(vertices: np.ndarray, faces: np.ndarray, K: np.ndarray,
                    cam_from_obj: np.ndarray, height: int, width: int,
                    point_area: float = 0.0) -> np.ndarray:
    """Binary mask (H, W) of a mesh (V, 3), (F, 3) projected at a pose; triangles with a
    vertex behind the camera are dropped.

    Each triangle is filled on its own (fillPoly given many polygons fills by the even-odd
    rule and cuts holes where triangles overlap, as front and back faces of a closed mesh do).
    Triangles under point_area px mark the pixel under their centroid instead: a 20k-face
    mesh on a small raster then costs about 1 ms, not one call per face.
    """
    mask = np.zeros((height, width), np.uint8)
    if len(faces) == 0:
        return mask.astype(bool)
    points = vertices @ cam_from_obj[:3, :3].T + cam_from_obj[:3, 3]
    front = (points[faces, 2] > 1e-9).all(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):  # points behind are dropped here
        uv = points @ K.T
        uv = uv[:, :2] / uv[:, 2:]
    triangles = uv[faces[front]]  # (F, 3, 2)
    triangles = triangles[np.isfinite(triangles).all(axis=(1, 2))
                          & (np.abs(triangles) < 1e6).all(axis=(1, 2))]
    edge1, edge2 = triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]
    area = 0.5 * np.abs(edge1[:, 0] * edge2[:, 1] - edge1[:, 1] * edge2[:, 0])
    small = area < point_area
    centre = np.round(triangles[small].mean(axis=1)).astype(int)
    inside = (centre[:, 0] >= 0) & (centre[:, 0] < width) & (centre[:, 1] >= 0) \
        & (centre[:, 1] < height)
    mask[centre[inside, 1], centre[inside, 0]] = 1
    for tri in np.round(triangles[~small] * (1 << _SUBPIXEL_BITS)).astype(np.int32):
        cv2.fillConvexPoly(mask, tri, 1, lineType=cv2.LINE_8, shift=_SUBPIXEL_BITS)
    return mask.astype(bool)


def silhouette_raster(vertices: np.ndarray, faces: np.ndarray, K: np.ndarray,
                      cam_from_obj: np.ndarray, image_size: int, side: int) -> np.ndarray:
    """Binary mask (side, side) of the mesh at a pose in the square image of side image_size
    px with intrinsics K (3, 3), drawn at side px (OpenCV pixel centres); all False if a vertex
    lies behind the camera or there is no mesh. OpenCV also fills the pixels that the
    triangles' edges cross, so silhouettes grow by up to one pixel."""
    if len(faces) == 0 or (
            (vertices @ cam_from_obj[:3, :3].T + cam_from_obj[:3, 3])[:, 2] <= 0).any():
        return np.zeros((side, side), bool)
    raster_from_image = scale_crop_matrix(0.0, 0.0, image_size, side)
    return silhouette_mask(vertices, faces, raster_from_image @ K, cam_from_obj, side, side,
                           point_area=1.0)


def cell_coverage(raster: np.ndarray, cells: int) -> np.ndarray:
    """(cells, cells) the fraction of each cell that a mask (S, S), S a multiple of cells,
    covers."""
    k = raster.shape[0] // cells
    return raster.reshape(cells, k, cells, k).mean(axis=(1, 3))


def silhouette_cells(vertices: np.ndarray, faces: np.ndarray, K: np.ndarray,
                     cam_from_obj: np.ndarray, image_size: int, cells: int,
                     supersample: int = 8) -> np.ndarray:
    """Fraction of each cell that the mesh covers when seen at `cam_from_obj`.

    Args:
        vertices: (P, 3) in the object's frame; faces: (F, 3) vertex indices;
        K: (3, 3) of the square image of side image_size px (OpenCV pixel centres);
        cells: the grid's side (image_size / stride).
    Returns:
        (cells, cells) floats in [0, 1]; all zeros if a vertex lies behind the camera or there
        is no mesh. Each cell is sampled supersample x supersample times (silhouette_raster).
    """
    raster = silhouette_raster(vertices, faces, K, cam_from_obj, image_size, cells * supersample)
    return cell_coverage(raster, cells)


def soft_iou(a: np.ndarray, b: np.ndarray) -> float:
    """sum(min(a, b)) / sum(max(a, b)) of two maps in [0, 1] of one shape; 0 for two empty maps."""
    union = float(np.maximum(a, b).sum())
    return float(np.minimum(a, b).sum()) / union if union > 0 else 0.0
