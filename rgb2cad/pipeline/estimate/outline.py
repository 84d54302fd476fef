"""What estimation derives from a repository's outline mesh: the coarse meshes of the fits,
the edges of the edge search and the edge templates. Each is computed once per object and
kept by an OutlineCache (an Estimator holds one), since every photo asks for them again."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

from rgb2cad.cache.repository import ObjectRepository
from rgb2cad.geometry.edge_templates import EdgeTemplates, edge_templates
from rgb2cad.geometry.edges import MeshEdges, mesh_edges
from rgb2cad.geometry.silhouette import mesh_winding
from rgb2cad.pipeline.meshes import decimate

log = logging.getLogger(__name__)

# The share of an outline's edges with one face above which its mesh is most likely a face
# soup (a repository exported before export welded meshes, pipeline.meshes.weld): every
# such edge reads as a contour. A closed mesh has none; Pix3D's unwelded chairs had 66-78%.
OPEN_EDGES_WARNING = 0.5


def open_edge_share(edges: MeshEdges) -> float:
    """The share of the edges (E,) that border one face only (0 where there are none)."""
    return float((edges.faces[:, 1] < 0).mean()) if len(edges.faces) else 0.0


def _checked(repo: ObjectRepository, edges: MeshEdges) -> MeshEdges:
    """The edges, with a warning where most border one face (OPEN_EDGES_WARNING)."""
    share = open_edge_share(edges)
    if share > OPEN_EDGES_WARNING:
        log.warning("%s: %.0f%% of its outline's edges border one face, which reads as "
                    "contours everywhere: re-export the repository (`rgb2cad export`), "
                    "which welds the mesh, or repair the CAD file", repo.object_id,
                    100 * share)
    return edges


def outline_centre(repo: ObjectRepository) -> np.ndarray:
    """(3,) the centre of the outline mesh's bounding box, object frame (0 without one)."""
    if len(repo.outline_vertices) == 0:
        return np.zeros(3)
    return (repo.outline_vertices.min(axis=0) + repo.outline_vertices.max(axis=0)) / 2


def _name(kind: str, *params) -> str:
    """The name of a derived entry (ObjectRepository.derived): its kind and settings."""
    return "-".join([kind, *(f"{p:g}" if isinstance(p, float) else str(p) for p in params)])


class OutlineCache:
    """Per object id: coarse outlines, their edges and edge templates, kept once computed.
    Each is taken from the repository's derived entries (computed at export, `derive`)
    where it holds them for the settings asked, else computed at the first photo."""

    def __init__(self) -> None:
        self._kept: dict[tuple, object] = {}

    def _get(self, repo: ObjectRepository, name: str, make, decode):
        key = (repo.object_id, name)
        if key not in self._kept:
            stored = repo.derived.get(name)
            self._kept[key] = make() if stored is None else decode(stored)
        return self._kept[key]

    def coarse(self, repo: ObjectRepository, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
        """(vertices (P, 3), faces (F, 3)): the outline mesh decimated to at most max_faces
        (decimate)."""
        return self._get(repo, _name("coarse", max_faces), lambda: decimate(
            repo.outline_vertices, repo.outline_faces, max_faces),
            lambda d: (d["vertices"], d["faces"]))

    def fit_repository(self, repo: ObjectRepository, max_faces: int) -> ObjectRepository:
        """The repository with its outline coarsened to at most max_faces for pose fits (the
        outline itself where it has no more), and that outline's winding measured."""
        def make():
            if len(repo.outline_faces) <= max_faces:
                vertices, faces = repo.outline_vertices, repo.outline_faces
            else:
                vertices, faces = self.coarse(repo, max_faces)
            # In the kernels' types once, not at each of a photo's thousand rasters.
            vertices = np.ascontiguousarray(vertices, dtype=np.float64)
            faces = np.ascontiguousarray(faces, dtype=np.int64)
            return dataclasses.replace(repo, outline_vertices=vertices, outline_faces=faces,
                                       outline_winding=mesh_winding(vertices, faces))

        return self._get(repo, _name("fit", max_faces), make, None)  # never stored

    def edges(self, repo: ObjectRepository, max_faces: int, occluder_faces: int,
              crease_deg: float = 45.0) -> MeshEdges:
        """The edges (geometry.edges.mesh_edges, creases from crease_deg) of the outline
        coarsened to at most max_faces, their visibility tested against one of
        occluder_faces."""
        def decode(d):
            vertices, faces = self.coarse(repo, occluder_faces)
            return _checked(repo, MeshEdges(
                d["ends"], d["faces"], d["crease"], d["normals"], d["centres"],
                np.asarray(vertices, float), np.asarray(faces, np.int64),
                mesh_winding(vertices, faces)))

        return self._get(repo, _name("edges", max_faces, occluder_faces, float(crease_deg)),
                         lambda: _checked(repo, mesh_edges(
                             *self.coarse(repo, max_faces), crease_deg,
                             occluder=self.coarse(repo, occluder_faces))),
                         decode)

    def templates(self, repo: ObjectRepository, max_faces: int, occluder_faces: int,
                  views: int, points: int, crease_deg: float = 45.0) -> EdgeTemplates:
        """Edge templates (geometry.edge_templates) of edges(max_faces, occluder_faces,
        crease_deg) about the outline's box centre."""
        def decode(d):
            # The roll boxes' bounding points, where export stored them (per roll count);
            # the compiled loops do not check indices, so one that does not fit is computed.
            views, points = d["points"].shape[:2]
            extremes = {int(key.split("-")[1]): np.asarray(value, np.int64)
                        for key, value in d.items() if key.startswith("extremes-")}
            extremes = {rolls: value for rolls, value in extremes.items()
                        if value.shape == (views, rolls, 4)
                        and (value.size == 0 or 0 <= value.min() <= value.max() < points)}
            return EdgeTemplates(d["rotations"], d["points"], d["normals"], d["valid"],
                                 d["centre"], float(d["depth"]), extremes)

        name = _name("templates", max_faces, occluder_faces, views, points, float(crease_deg))
        return self._get(repo, name, lambda: edge_templates(
            self.edges(repo, max_faces, occluder_faces, crease_deg), outline_centre(repo),
            repo.size, views, points), decode)


def derive(repo: ObjectRepository, config) -> dict[str, dict[str, np.ndarray]]:
    """What estimation with `config` (EstimateConfig) derives from the repository's outline
    mesh, as named arrays for ObjectRepository.derived: the coarse meshes of the fits and
    the edges, the edges, and the edge templates where the config uses them. Export stores
    them, so that no process computes them at its first photo. None without an outline."""
    if len(repo.outline_faces) == 0:
        return {}
    cache, out = OutlineCache(), {}
    fit, faces = config.verify.fit_faces, config.edges.faces
    crease = float(config.edges.crease_deg)
    for count in sorted({fit, faces}):
        vertices, triangles = cache.coarse(repo, count)
        out[_name("coarse", count)] = {"vertices": np.asarray(vertices, float),
                                       "faces": np.asarray(triangles, np.int64)}
    edges = cache.edges(repo, faces, fit, crease)
    out[_name("edges", faces, fit, crease)] = {
        "ends": edges.ends, "faces": edges.faces, "crease": edges.crease,
        "normals": edges.normals, "centres": edges.centres}
    settings = config.templates
    if settings.candidates > 0:
        t = cache.templates(repo, faces, fit, settings.views, settings.points, crease)
        out[_name("templates", faces, fit, settings.views, settings.points, crease)] = {
            "rotations": t.rotations, "points": t.points, "normals": t.normals,
            "valid": t.valid, "centre": t.centre, "depth": np.float64(t.depth),
            f"extremes-{settings.rolls}": t.extremes(settings.rolls).astype(np.int32)}
    return out
