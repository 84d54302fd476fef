"""Edges of a textureless model against the edges of a photo (beyond the paper).

A CAD model shows in a photo mostly by its edges: the occluding contour and the creases
between faces. At the right pose they lie on the photo's intensity edges with the same
orientation, a sharp test of a pose where a silhouette on the 16 x 16 cell grid is blunt.

    edges = mesh_edges(vertices, faces)                 # once per model
    field = photo_edge_field(crop_rgb)                  # once per photo crop
    score = edge_agreement(field, edges, K, cam_from_obj, depth_tolerance)
    llr = edge_evidence(field, edges, K, cam_from_obj, depth_tolerance, tau_px,
                        chance_agreement(field, tau_px), norm_points)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np

from rgb2cad.geometry.crop import scale_crop_matrix
from rgb2cad.geometry.edge_kernels import edge_icp, edge_samples, evidence_sum
from rgb2cad.geometry.raster_kernels import bounding_sphere, depth_of, min_depth
from rgb2cad.geometry.silhouette import mesh_winding

EDGE_STEP_PX = 2.0  # visible_edge_samples' default spacing of the edge points, px
EDGE_RASTER_SCALE = 4  # ...and of its visibility z-buffer: a quarter of the image's side
CHANCE_WINDOW_PX = 15  # chance_agreement's window, px


@dataclass(frozen=True)
class MeshEdges:
    """The edges of a mesh, each with the one or two faces it borders."""

    ends: np.ndarray  # (E, 2, 3) end points, object frame
    faces: np.ndarray  # (E, 2) adjacent faces; the second is -1 on an open border
    crease: np.ndarray  # (E,) bool: its faces meet at more than the crease angle
    normals: np.ndarray  # (F, 3) unit face normals, object frame (0 for degenerate faces)
    centres: np.ndarray  # (F, 3) face centroids
    vertices: np.ndarray  # (P', 3) the occluder mesh of the visibility raster
    triangles: np.ndarray  # (F', 3)
    winding: int = 0  # the occluder's geometry.silhouette.mesh_winding

    @cached_property
    def ends_sphere(self) -> np.ndarray:
        """(4,) the end points' bounding sphere (raster_kernels.bounding_sphere), computed
        once: every score and ICP step of a search asks for it."""
        return bounding_sphere(self.ends)

    @cached_property
    def face_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """(normals (3, F), centres (3, F)) float64, one row a coordinate, as the compiled
        loops take them (edge_kernel_arguments), transposed once."""
        return (np.ascontiguousarray(self.normals.T, dtype=np.float64),
                np.ascontiguousarray(self.centres.T, dtype=np.float64))


def mesh_edges(vertices: np.ndarray, faces: np.ndarray, crease_deg: float = 45.0,
               occluder: tuple[np.ndarray, np.ndarray] | None = None) -> MeshEdges:
    """The edges of a mesh (V, 3), (F, 3). Edges of more than two faces keep the first two.
    `occluder` (vertices, faces), a coarser mesh of the same model, makes the visibility
    raster cheaper; by default the mesh itself."""
    vertices = np.asarray(vertices, float)
    faces = np.asarray(faces, np.int64)
    tri = vertices[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.where(length > 1e-12, normals / np.maximum(length, 1e-300), 0.0)
    pairs = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)  # (3F, 2)
    owner = np.repeat(np.arange(len(faces)), 3)
    unique, inverse = np.unique(pairs, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    order = np.argsort(inverse, kind="stable")
    sorted_edge = inverse[order]
    start = np.searchsorted(sorted_edge, np.arange(len(unique)))
    count = np.bincount(inverse, minlength=len(unique))
    first = owner[order[start]]
    second = np.where(count > 1, owner[order[np.minimum(start + 1, len(order) - 1)]], -1)
    adjacent = np.stack([first, second], axis=1)
    cos_angle = np.einsum("ij,ij->i", normals[first], normals[np.maximum(second, 0)])
    crease = (second >= 0) & (cos_angle < np.cos(np.radians(crease_deg)))
    occluder_v, occluder_f = (vertices, faces) if occluder is None else occluder
    return MeshEdges(vertices[unique], adjacent, crease, normals, tri.mean(axis=1),
                     np.asarray(occluder_v, float), np.asarray(occluder_f, np.int64),
                     mesh_winding(occluder_v, occluder_f))


@dataclass(frozen=True)
class EdgeField:
    """A photo's edges, for lookups: the distance to the nearest edge pixel and the unit
    intensity gradient there."""

    distance: np.ndarray  # (H, W) px
    gradient: np.ndarray  # (H, W, 2) unit (gx, gy) of the nearest edge pixel
    nearest: np.ndarray  # (H, W, 2) (u, v) of the nearest edge pixel
    _closeness: dict = field(default_factory=dict, compare=False, repr=False)
    _chance: dict = field(default_factory=dict, compare=False, repr=False)

    def closeness(self, tau_px: float) -> np.ndarray:
        """(H, W) exp(-d^2 / 2 tau^2) of each pixel's distance d to the nearest edge, kept
        per tau: the scores look it up some thousand times a photo."""
        if tau_px not in self._closeness:
            self._closeness[tau_px] = np.exp(
                -0.5 * (self.distance.astype(np.float64) / tau_px) ** 2)
        return self._closeness[tau_px]

    def chance(self, tau_px: float, window_px: int = CHANCE_WINDOW_PX) -> np.ndarray:
        """(H, W) float32 geometry.edges.chance_agreement's map, kept per tau and window:
        each of a photo's scorers asks for it."""
        key = (tau_px, window_px)
        if key not in self._chance:
            near = np.exp(-0.5 * (np.minimum(self.distance, 1e3) / tau_px) ** 2)
            self._chance[key] = (cv2.blur(near.astype(np.float32), (window_px, window_px))
                                 * (2.0 / np.pi))
        return self._chance[key]


def photo_edge_field(rgb: np.ndarray, low: float = 30.0, high: float = 90.0,
                     blur_sigma: float = 1.0) -> EdgeField:
    """Canny edges of an image (H, W, 3) uint8, as an EdgeField."""
    gray = cv2.GaussianBlur(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), (0, 0), blur_sigma)
    edge = cv2.Canny(gray, low, high) > 0
    gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)
    norm = np.maximum(np.hypot(gx, gy), 1e-6)
    unit = np.stack([gx / norm, gy / norm], axis=-1)
    if not edge.any():
        return EdgeField(np.full(edge.shape, np.inf, np.float32), np.zeros((*edge.shape, 2)),
                         np.zeros((*edge.shape, 2)))
    distance, label = cv2.distanceTransformWithLabels((~edge).astype(np.uint8), cv2.DIST_L2, 5,
                                                      labelType=cv2.DIST_LABEL_PIXEL)
    ys, xs = np.nonzero(edge)
    by_label = np.zeros((label.max() + 1, 2), np.float32)
    by_label[label[ys, xs]] = unit[ys, xs]
    where = np.zeros((label.max() + 1, 2), np.float32)
    where[label[ys, xs]] = np.stack([xs, ys], axis=1)
    return EdgeField(distance, by_label[label], where[label])


def edge_kernel_arguments(edges: MeshEdges, K: np.ndarray, size: int,
                          step_px: float = EDGE_STEP_PX,
                          raster_scale: int = EDGE_RASTER_SCALE) -> tuple:
    """The compiled edge loops' view of a model's edges in an image of side `size` px with
    intrinsics K (3, 3), in their types: (ends (E, 2, 3), their bounding sphere (4,)
    (raster_kernels.bounding_sphere), adjacent faces (E, 2), crease (E,), face normals and
    centres (3, F) (one row a coordinate), the occluder's vertices (V, 3), faces (T, 3) and
    front sign, K, K_zbuf = raster_from_image @ K, the z-buffer's side zside = size /
    raster_scale, raster_from_image (3, 3), step_px), as edge_kernels.edge_samples, edge_icp and
    score_kernels.edge_pose_score take them."""
    def f64(a):
        return np.ascontiguousarray(a, dtype=np.float64)

    def i64(a):
        return np.ascontiguousarray(a, dtype=np.int64)

    K = f64(K)
    zside = max(1, size // raster_scale)
    raster_from_image = scale_crop_matrix(0.0, 0.0, size, zside)
    return (f64(edges.ends), edges.ends_sphere, i64(edges.faces),
            np.ascontiguousarray(edges.crease, dtype=bool),
            *edges.face_rows, f64(edges.vertices),
            i64(edges.triangles).reshape(-1, 3), -int(edges.winding), K,
            raster_from_image @ K, zside, raster_from_image, float(step_px))


def visible_edge_samples(edges: MeshEdges, K: np.ndarray, cam_from_obj: np.ndarray, size: int,
                         depth_tolerance: float, step_px: float = EDGE_STEP_PX,
                         raster_scale: int = EDGE_RASTER_SCALE, with_points: bool = False,
                         with_contour: bool = False):
    """Points along the model's visible contour and crease edges at a pose, in the image
    (side `size` px, intrinsics K (3, 3)), every step_px.

    An edge is drawn where it is a crease with a face towards the camera, or a contour (one
    face towards the camera, the other away or missing). A point is visible unless a z-buffer
    of side size / raster_scale holds something nearer than depth_tolerance (CAD units).
    Returns (uv (S, 2) px, direction (S, 2) unit image direction of each point's edge), and
    with_points their camera-frame points (S, 3) too, and with_contour (last) whether each
    lies on the contour (S,) bool (else on a crease).
    """
    cam_from_obj = np.ascontiguousarray(cam_from_obj, dtype=np.float64)
    if min_depth(edges.ends.reshape(-1, 3), cam_from_obj) <= 1e-9:
        empty = (np.zeros((0, 2)), np.zeros((0, 2)))
        empty += (np.zeros((0, 3)),) if with_points else ()
        return empty + ((np.zeros(0, bool),) if with_contour else ())
    (ends, _, adjacent, crease, normals, centres, occluder_vertices, occluder_faces,
     occluder_sign, K, K_zbuf, zside, raster_from_image, step_px) = edge_kernel_arguments(
        edges, K, size, step_px, raster_scale)
    zbuf = depth_of(cam_from_obj, occluder_vertices, occluder_faces, occluder_sign, K_zbuf,
                    zside, zside)
    uv, direction, points, contour = edge_samples(
        ends, adjacent, crease, normals, centres, K, cam_from_obj, step_px, zbuf,
        raster_from_image, float(depth_tolerance))
    out = (uv, direction)
    out += (points,) if with_points else ()
    return out + ((contour,) if with_contour else ())


def edge_agreement(field: EdgeField, edges: MeshEdges, K: np.ndarray, cam_from_obj: np.ndarray,
                   depth_tolerance: float, tau_px: float = 2.0) -> float:
    """Mean over the model's visible edge points at a pose (visible_edge_samples) of
    exp(-d^2 / 2 tau^2) x |cos| of the angle between the edge's normal and the photo's
    gradient at the nearest photo edge (d px away); 0 with no visible edge. In [0, 1]."""
    size = field.distance.shape[0]
    uv, direction = visible_edge_samples(edges, K, cam_from_obj, size, depth_tolerance)
    if len(uv) == 0:
        return 0.0
    agree, _ = _point_agreement(field, uv, direction, tau_px)
    return float(agree.sum() / len(uv))


def chance_agreement(field: EdgeField, tau_px: float,
                     window_px: int = CHANCE_WINDOW_PX) -> np.ndarray:
    """(H, W) the agreement (edge_agreement's, per point) that an edge point of random
    direction would find at each pixel: the mean of exp(-d^2 / 2 tau^2) over a window_px
    square around it, times 2 / pi (the mean |cos| of a random angle); EdgeField.chance."""
    return field.chance(float(tau_px), int(window_px))


def edge_log_likelihood_ratio(agree: np.ndarray, chance: np.ndarray, contour: np.ndarray,
                              p_contour: float = 0.9, p_crease: float = 0.5) -> float:
    """Sum over edge points (S,) of the log-likelihood ratio of their agreement `agree` in
    [0, 1] under the pose against chance: a log(p / c) + (1 - a) log((1 - p) / (1 - c)), with
    p the share of a contour's (p_contour) or a crease's (p_crease) points that show in a
    photo and c the chance agreement there (clipped to 0.02-0.8). A point that agrees where
    edges are rare adds much; a crease that does not show costs little, a contour more."""
    c = np.clip(chance, 0.02, 0.8)
    p = np.where(contour, p_contour, p_crease)
    return float((agree * np.log(p / c) + (1 - agree) * np.log((1 - p) / (1 - c))).sum())


def edge_evidence(field: EdgeField, edges: MeshEdges, K: np.ndarray, cam_from_obj: np.ndarray,
                  depth_tolerance: float, tau_px: float, chance: np.ndarray, norm_points: float,
                  p_contour: float = 0.9, p_crease: float = 0.5) -> float:
    """The photo's edges as evidence for a pose: edge_log_likelihood_ratio of the model's
    visible edge points (their agreement as in edge_agreement; points off the image agree 0
    with chance 0.1) over norm_points, a count that does not depend on the pose (the mean
    agreement favours a pose that hides edges which show weakly); -inf with no visible
    edge. `chance` is chance_agreement(field, tau_px)."""
    size = field.distance.shape[0]
    uv, direction, contour = visible_edge_samples(edges, K, cam_from_obj, size,
                                                  depth_tolerance, with_contour=True)
    if len(uv) == 0:
        return -np.inf
    return evidence_sum(uv, direction, contour, field.closeness(float(tau_px)),
                        field.gradient, chance, float(p_contour), float(p_crease)) / norm_points


def _point_agreement(field: EdgeField, uv: np.ndarray, direction: np.ndarray,
                     tau_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Each edge point's agreement (S,), exp(-d^2 / 2 tau^2) x |cos| between its edge's
    normal and the photo's gradient at the nearest photo edge (0 off the image), and which
    points (S,) bool lie on the image; uv and direction (S, 2) as visible_edge_samples."""
    inside, d, g, _ = _field_at(field, uv)
    agree = np.zeros(len(uv))
    agree[inside] = np.exp(-0.5 * (d / tau_px) ** 2) * np.abs(
        (g * _normals(direction[inside])).sum(axis=1))
    return agree, inside


def _field_at(field: EdgeField, uv: np.ndarray):
    """Which points uv (S, 2) fall on the field's pixels, and there the distance (S',), the
    gradient (S', 2) and the nearest edge pixel (S', 2)."""
    pixel = np.round(uv).astype(np.int64)
    h, w = field.distance.shape
    inside = (pixel >= 0).all(axis=1) & (pixel[:, 0] < w) & (pixel[:, 1] < h)
    px, py = pixel[inside, 0], pixel[inside, 1]
    return inside, field.distance[py, px], field.gradient[py, px], field.nearest[py, px]


def _normals(direction: np.ndarray) -> np.ndarray:
    """Unit image normals (S, 2) of unit edge directions (S, 2)."""
    return np.stack([-direction[:, 1], direction[:, 0]], axis=1)


def align_edges(field: EdgeField, edges: MeshEdges, K: np.ndarray, cam_from_obj: np.ndarray,
                depth_tolerance: float, iterations: int = 8, start_px: float = 12.0,
                end_px: float = 3.0, min_cos: float = 0.7) -> np.ndarray:
    """Edge ICP: the pose (4, 4) moved so that the model's visible edge points land on the
    photo's edges. Each iteration pairs every point with the nearest photo edge pixel within
    a radius (start_px shrinking to end_px) whose gradient is within acos(min_cos) of the
    edge's normal, moves it along that normal onto the photo edge's line (no sliding along
    the edge), and refines the pose on those pairs (least squares, edge_kernels.refine_pose);
    with fewer than 6 pairs it stops."""
    return edge_icp(field.distance, field.gradient, field.nearest,
                    *edge_kernel_arguments(edges, K, field.distance.shape[0]),
                    float(depth_tolerance), np.ascontiguousarray(cam_from_obj, dtype=np.float64),
                    int(iterations), float(start_px), float(end_px), float(min_cos))
