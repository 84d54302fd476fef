"""Edge templates: a global search of the rotation on a photo's edges (beyond the paper).

The learned matches and the placed repository views give pose candidates near the answer
for most photos, but for thin or nearly symmetric models none of them may lie within reach
of a local search. Edge templates cover every rotation: the model's visible contour and
crease edges seen from `views` directions spread evenly over the sphere, each turned about
the camera axis by `rolls` angles, scaled and moved onto the photo's object box, and scored
on the photo's edges (the agreement of geometry.edges). No training is needed.

    templates = edge_templates(edges, centre, size)      # once per model
    found = match_templates(field, templates, K, box)    # per photo: the best few
    cam_from_obj = template_pose(templates, found[0], K)
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

from rgb2cad.geometry.edges import MeshEdges, visible_edge_samples
from rgb2cad.geometry.template_kernels import best_templates, roll_extremes


def sphere_directions(count: int) -> np.ndarray:
    """(count, 3) unit vectors spread evenly over the sphere (a Fibonacci lattice)."""
    # The mirror image (y -> -y) of pipeline.export.fibonacci_directions, which picks the
    # repository views; the templates' figures were measured on this one, and the mirror
    # scores differently by chance (0.806 against 0.824 on the demo's 108 views).
    k = np.arange(count) + 0.5
    z = 1.0 - 2.0 * k / count
    azimuth = np.pi * (1.0 + 5.0 ** 0.5) * k
    r = np.sqrt(np.maximum(0.0, 1.0 - z ** 2))
    return np.stack([r * np.cos(azimuth), r * np.sin(azimuth), z], axis=1)


def look_along(direction: np.ndarray) -> np.ndarray:
    """cam_from_obj rotation (3, 3) of a camera whose optical axis (+z) points along
    `direction` (3,), object frame; the camera's x axis is level with the object's xy plane
    where it can be (any choice would do: the rolls cover the rest)."""
    z = direction / np.linalg.norm(direction)
    helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z])


def rotation_onto(ray: np.ndarray) -> np.ndarray:
    """(3, 3) the smallest rotation that takes the optical axis (0, 0, 1) onto `ray` (3,)."""
    r = ray / np.linalg.norm(ray)
    # (0, 0, 1) x r, written out: np.cross costs ten times a template's other arithmetic.
    axis = np.array([-r[1], r[0], 0.0])
    length = np.linalg.norm(axis)
    if length < 1e-12:
        return np.eye(3)
    return cv2.Rodrigues(axis / length * np.arctan2(length, r[2]))[0]


@dataclass(frozen=True)
class EdgeTemplates:
    """The model's visible edges seen from evenly spread directions, at a canonical pose
    (the model's centre on the optical axis at `depth`), in normalised image coordinates
    (x / z, y / z)."""

    rotations: np.ndarray  # (V, 3, 3) cam_from_obj of each direction, before any roll
    points: np.ndarray  # (V, P, 2) float32 edge points, normalised coordinates
    normals: np.ndarray  # (V, P, 2) float32 unit image normals of their edges
    valid: np.ndarray  # (V,) bool: any edge is visible (else the view's points are 0)
    centre: np.ndarray  # (3,) the object point on the optical axis, object frame
    depth: float  # its canonical depth, CAD units
    _extremes: dict = field(default_factory=dict, compare=False, repr=False)

    def extremes(self, rolls: int) -> np.ndarray:
        """(V, rolls, 4) template_kernels.roll_extremes at roll_angles(rolls), kept per count:
        every photo fits the same boxes."""
        if rolls not in self._extremes:
            self._extremes[rolls] = roll_extremes(np.ascontiguousarray(self.points),
                                                  roll_angles(rolls))
        return self._extremes[rolls]


def roll_angles(rolls: int) -> np.ndarray:
    """(rolls,) the turns about the optical axis of match_templates, radians."""
    return np.arange(rolls) * 2 * np.pi / rolls


def edge_templates(edges: MeshEdges, centre: np.ndarray, size: float, views: int = 400,
                   points: int = 96, image_px: int = 256) -> EdgeTemplates:
    """Templates of a model's edges (geometry.edges.mesh_edges) from `views` directions,
    each keeping `points` of its visible edge points (evenly along the samples; repeated
    where fewer are visible).

    The canonical camera sees the model (bounding-box diagonal `size`) across about half of
    an image of image_px, so that the visibility raster resolves its parts."""
    depth = 3.0 * size
    focal = image_px / 2 * depth / size
    K = np.array([[focal, 0.0, image_px / 2 - 0.5], [0.0, focal, image_px / 2 - 0.5],
                  [0.0, 0.0, 1.0]])
    directions = sphere_directions(views)
    rotations = np.stack([look_along(d) for d in directions])
    out_points = np.zeros((views, points, 2), np.float32)
    out_normals = np.zeros((views, points, 2), np.float32)
    valid = np.zeros(views, bool)
    for v, rotation in enumerate(rotations):
        pose = np.eye(4)
        pose[:3, :3] = rotation
        pose[:3, 3] = np.array([0.0, 0.0, depth]) - rotation @ centre
        uv, direction = visible_edge_samples(edges, K, pose, image_px, 0.03 * size)
        if len(uv) == 0:
            continue
        keep = np.linspace(0, len(uv) - 1, points).round().astype(int)
        out_points[v] = (uv[keep] - K[:2, 2]) / focal
        out_normals[v] = np.stack([-direction[keep, 1], direction[keep, 0]], axis=1)
        valid[v] = True
    return EdgeTemplates(rotations, out_points, out_normals, valid, np.asarray(centre, float),
                         depth)


@dataclass(frozen=True)
class TemplateMatch:
    """One template on a photo: pixel = scale x focal x (rolled normalised point) + offset,
    as if the model's centre were at the template's depth / scale."""

    score: float
    view: int
    roll: float  # radians, about the optical axis
    scale: float  # the template's depth over the photo's
    offset: np.ndarray  # (2,) px, where the model's centre projects


def match_templates(field, templates: EdgeTemplates, K: np.ndarray,
                    box: tuple[float, float, float, float], rolls: int = 36,
                    tau_px: float = 4.0, count: int = 8, threads: int = 1,
                    map_shares: Callable[[Callable, list], list] | None = None
                    ) -> list[TemplateMatch]:
    """The `count` best templates (each view at `rolls` turns about the optical axis) on a
    photo's edges (geometry.edges.EdgeField, intrinsics K (3, 3)), each scaled and moved so
    that the box of its points fills the photo's object `box` (x0, y0, x1, y1, px) along
    the axis that the box fills more (the other may be cut by an occluder). The score is
    edge_agreement's: exp(-d^2 / 2 tau^2) x |cos| between the edge's normal and the photo's
    gradient, averaged over the template's points. At most one match per view (its best
    roll, by a compiled loop, template_kernels.best_templates, which stops summing a roll that
    can no longer be among the `count` best and holds no lock: `threads` threads score a
    share of the views each, by map_shares(function, shares) where given (a caller's
    threads), else a pool of their own)."""
    angles = roll_angles(rolls)
    closeness = field.closeness(float(tau_px))
    extremes = templates.extremes(rolls)
    shares = np.array_split(np.arange(len(templates.points)), max(1, threads))

    def scored(views: np.ndarray):
        return best_templates(templates.points[views], templates.normals[views],
                              templates.valid[views], extremes[views], angles,
                              np.asarray(box, np.float64), float(K[0, 0]), float(K[1, 1]),
                              closeness, field.gradient, count)

    if len(shares) == 1:
        parts = [scored(shares[0])]
    elif map_shares is not None:
        parts = map_shares(scored, shares)
    else:
        with ThreadPoolExecutor(len(shares)) as pool:
            parts = list(pool.map(scored, shares))
    score, roll, scale, offset = (np.concatenate(arrays) for arrays in zip(*parts, strict=True))
    order = np.argsort(-score)[:count]
    return [TemplateMatch(float(score[i]), int(i), float(angles[roll[i]]), float(scale[i]),
                          offset[i].astype(float)) for i in order]


def template_pose(templates: EdgeTemplates, match: TemplateMatch, K: np.ndarray) -> np.ndarray:
    """cam_from_obj (4, 4) of a template match: the template's rotation, rolled, with the
    model's centre on the ray through match.offset at the depth that the scale gives, and
    turned with that ray so that the model looks as it did on the optical axis."""
    c, s = np.cos(match.roll), np.sin(match.roll)
    roll = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    ray = np.linalg.solve(K, np.array([*match.offset, 1.0]))
    onto = rotation_onto(ray)
    depth = templates.depth / match.scale
    pose = np.eye(4)
    pose[:3, :3] = onto @ roll @ templates.rotations[match.view]
    pose[:3, 3] = onto @ np.array([0.0, 0.0, depth]) - pose[:3, :3] @ templates.centre
    return pose
