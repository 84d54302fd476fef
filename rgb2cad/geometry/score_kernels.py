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

from rgb2cad.geometry.edge_kernels import (
    edge_samples,
    evidence_sum,
    nearest_rotation,
    projected_similarity,
)
from rgb2cad.geometry.raster_kernels import (
    block_means_in_box,
    depth_of,
    in_front,
    silhouette_box_of,
    soft_iou_of,
)
from rgb2cad.geometry.region_kernels import rim_agreement_in_box


@njit(cache=True, nogil=True)
def edge_pose_score(pose: np.ndarray,
                    fit_vertices: np.ndarray, fit_faces: np.ndarray, fit_sign: int,
                    K_fit: np.ndarray, side: int, prob_map: np.ndarray,
                    bins: np.ndarray, band_px: int, spans: np.ndarray, n_bins: int,
                    ends: np.ndarray, ends_sphere: np.ndarray, adjacent: np.ndarray,
                    crease: np.ndarray, normals: np.ndarray, centres: np.ndarray,
                    occluder_vertices: np.ndarray, occluder_faces: np.ndarray,
                    occluder_sign: int, K: np.ndarray, K_zbuf: np.ndarray, zside: int,
                    raster_from_image: np.ndarray, step_px: float, depth_tolerance: float,
                    closeness: np.ndarray, gradient: np.ndarray, chance: np.ndarray,
                    p_contour: float, p_crease: float, norm_points: float,
                    view_rotations: np.ndarray, described: np.ndarray, offsets: np.ndarray,
                    xyz: np.ndarray, cells: np.ndarray, descriptors: np.ndarray,
                    similarity: np.ndarray, K_desc: np.ndarray,
                    stride: float, h: int, w: int,
                    fit_power: float, region_power: float) -> float:
    """pipeline.estimate.scoring.edge_scorer's score of a pose (4, 4) with the evidence
    score: logistic(edge evidence) x (soft IoU x descriptor fit) ** fit_power x region **
    region_power, 0 where no edge point is seen. The silhouette and its region:
    silhouette_scores' arguments. The edges (geometry.edges.edge_kernel_arguments, ends to
    raster_from_image): visible over a z-buffer of side zside through K_zbuf =
    raster_from_image @ K, sampled every step_px, against the photo's closeness, gradient
    and chance (H, W) as geometry.edges.edge_evidence's. The descriptor fit:
    descriptor_score's arguments (view_rotations to w)."""
    if not in_front(ends.reshape(-1, 3), ends_sphere, pose, 1e-9):
        return 0.0
    zbuf = depth_of(pose, occluder_vertices, occluder_faces, occluder_sign, K_zbuf, zside,
                    zside)
    uv, direction, _, contour = edge_samples(ends, adjacent, crease, normals, centres, K, pose,
                                             step_px, zbuf, raster_from_image, depth_tolerance)
    if uv.shape[0] == 0:
        return 0.0
    llr = evidence_sum(uv, direction, contour, closeness, gradient, chance, p_contour,
                       p_crease) / norm_points
    agreement = 0.5 * (1.0 + math.tanh(0.5 * llr))
    iou, region = silhouette_scores(pose, fit_vertices, fit_faces, fit_sign, K_fit, side,
                                    prob_map, bins, band_px, spans, n_bins, True)
    descriptor = descriptor_score(pose, view_rotations, described, offsets, xyz, cells,
                                  descriptors, similarity, K_desc, stride, h, w)
    return agreement * (iou * descriptor) ** fit_power * region ** region_power


@njit(cache=True, nogil=True)
def descriptor_score(pose: np.ndarray, view_rotations: np.ndarray, described: np.ndarray,
                     offsets: np.ndarray, xyz: np.ndarray, cells: np.ndarray,
                     descriptors: np.ndarray, similarity: np.ndarray, K: np.ndarray,
                     stride: float, h: int, w: int) -> float:
    """pipeline.estimate.scoring.descriptor_fit of a pose (4, 4): of the repository view
    whose rotation (view_rotations (V, 3, 3)) is nearest the pose's among the described
    (V,) ones (those with keypoints), the mean similarity of its keypoints xyz[offsets[v]:
    offsets[v + 1]] (N, 3), object frame, to the photo's descriptors in the cell (of
    `stride` px, h x w of them, through K (3, 3)) each projects into, at least 0; 1 without
    views, 0 where none has keypoints. The similarities: edge_kernels.projected_similarity's
    of the cells' descriptors cells (h * w, D) and the keypoints' descriptors (N, D), kept
    in similarity (h * w, N) (NaN where not yet computed); points off the grid add 0."""
    if view_rotations.shape[0] == 0:
        return 1.0
    # The nearest view with keypoints: a thin part seen end-on may leave a view none, and
    # a pose near it would score 0 however well it fits.
    nearest = nearest_rotation(pose[:3, :3], view_rotations, described)
    if nearest < 0:
        return 0.0
    start, stop = offsets[nearest], offsets[nearest + 1]
    total = projected_similarity(xyz[start:stop], pose, K, stride, h, w, cells,
                                 descriptors[start:stop], similarity[:, start:stop])
    return max(0.0, total / (stop - start))


@njit(cache=True, nogil=True)
def silhouette_scores(pose: np.ndarray, fit_vertices: np.ndarray, fit_faces: np.ndarray,
                      fit_sign: int, K_fit: np.ndarray, side: int, prob_map: np.ndarray,
                      bins: np.ndarray, band_px: int, spans: np.ndarray, n_bins: int,
                      region: bool) -> tuple[float, float]:
    """(soft IoU, region agreement) of the model's silhouette at a pose (4, 4), one raster
    for both: the mesh fit_vertices (V, 3), fit_faces (F, 3) drawn at side px through K_fit,
    front_sign fit_sign (as fill_mesh's); the soft IoU of its cells' coverage with prob_map
    (c, c) (pipeline.estimate.scoring.silhouette_fit's), and with `region` the agreement of its
    rim with the colour bins (side, side) (geometry.region.region_agreement's: band_px,
    spans from element_spans, n_bins), else 1."""
    mask, (y0, y1, x0, x1) = silhouette_box_of(pose, fit_vertices, fit_faces, fit_sign, K_fit,
                                               side)
    # The raster's box, from the fill, spares both a scan of the whole raster.
    iou = soft_iou_of(block_means_in_box(mask, prob_map.shape[0], y0, y1, x0, x1), prob_map)
    agreement = (rim_agreement_in_box(bins, mask, y0, y1, x0, x1, band_px, spans, n_bins, 0.0)
                 if region else 1.0)
    return iou, agreement
