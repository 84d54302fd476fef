"""What estimation derives from a repository's outline mesh: the coarse meshes of the fits,
the edges of the edge search and the edge templates. Each is computed once per object and
kept by an OutlineCache (an Estimator holds one), since every photo asks for them again."""

from __future__ import annotations

import dataclasses

import numpy as np

from rgb2cad.cache.repository import ObjectRepository
from rgb2cad.geometry.edge_templates import EdgeTemplates, edge_templates
from rgb2cad.geometry.edges import MeshEdges, mesh_edges
from rgb2cad.pipeline.meshes import decimate


def outline_centre(repo: ObjectRepository) -> np.ndarray:
    """(3,) the centre of the outline mesh's bounding box, object frame (0 without one)."""
    if len(repo.outline_vertices) == 0:
        return np.zeros(3)
    return (repo.outline_vertices.min(axis=0) + repo.outline_vertices.max(axis=0)) / 2


class OutlineCache:
    """Per object id: coarse outlines, their edges and edge templates, kept once computed."""

    def __init__(self) -> None:
        self._kept: dict[tuple, object] = {}

    def _get(self, key: tuple, make):
        if key not in self._kept:
            self._kept[key] = make()
        return self._kept[key]

    def coarse(self, repo: ObjectRepository, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
        """(vertices (P, 3), faces (F, 3)): the outline mesh decimated to at most max_faces
        (decimate)."""
        return self._get(("coarse", repo.object_id, max_faces), lambda: decimate(
            repo.outline_vertices, repo.outline_faces, max_faces))

    def fit_repository(self, repo: ObjectRepository, max_faces: int) -> ObjectRepository:
        """The repository with its outline coarsened to at most max_faces for pose fits (the
        repository itself where it has no more)."""
        if len(repo.outline_faces) <= max_faces:
            return repo
        vertices, faces = self.coarse(repo, max_faces)
        return dataclasses.replace(repo, outline_vertices=vertices, outline_faces=faces)

    def edges(self, repo: ObjectRepository, max_faces: int, occluder_faces: int,
              crease_deg: float = 45.0) -> MeshEdges:
        """The edges (geometry.edges.mesh_edges, creases from crease_deg) of the outline
        coarsened to at most max_faces, their visibility tested against one of
        occluder_faces."""
        key = ("edges", repo.object_id, max_faces, occluder_faces, crease_deg)
        return self._get(key, lambda: mesh_edges(
            *self.coarse(repo, max_faces), crease_deg,
            occluder=self.coarse(repo, occluder_faces)))

    def templates(self, repo: ObjectRepository, max_faces: int, occluder_faces: int,
                  views: int, points: int, crease_deg: float = 45.0) -> EdgeTemplates:
        """Edge templates (geometry.edge_templates) of edges(max_faces, occluder_faces,
        crease_deg) about the outline's box centre."""
        key = ("templates", repo.object_id, max_faces, occluder_faces, views, points, crease_deg)
        return self._get(key, lambda: edge_templates(
            self.edges(repo, max_faces, occluder_faces, crease_deg), outline_centre(repo),
            repo.size, views, points))
