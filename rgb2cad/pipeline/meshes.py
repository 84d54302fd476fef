"""Finding CAD files, loading them with trimesh and refusing broken ones."""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")
# 3D formats users are likely to have that trimesh cannot read here: reported, not ignored.
UNSUPPORTED_SUFFIXES = (".fbx", ".3ds", ".blend", ".dae", ".step", ".stp", ".iges", ".igs",
                        ".usd", ".usdz", ".usdc", ".max", ".skp", ".x3d", ".3mf", ".wrl")


class MeshError(ValueError):
    """A CAD file that cannot be rendered; the message says why and what to do."""


@dataclass(frozen=True)
class CadFile:
    object_id: str  # path relative to the CAD folder, without suffix, with '/' separators
    path: Path  # absolute path
    rel_path: str  # path relative to the CAD folder


@dataclass(frozen=True)
class Mesh:
    vertices: np.ndarray  # (V, 3) float64, the file's own frame and units
    faces: np.ndarray  # (F, 3) int64, triangles with nonzero area only
    bounds: np.ndarray  # (2, 3) min and max corners of the vertices that faces use


def find_cad_files(cad_dir: Path) -> list[CadFile]:
    """Every file under `cad_dir` (recursive) with a mesh or known 3D suffix, sorted by id."""
    cad_dir = Path(cad_dir)
    if not cad_dir.is_dir():
        raise FileNotFoundError(f"{cad_dir}: CAD folder not found; pass an existing --cad-dir")
    files = []
    for path in sorted(cad_dir.rglob("*")):
        suffix = path.suffix.lower()
        if not path.is_file() or suffix not in MESH_SUFFIXES + UNSUPPORTED_SUFFIXES:
            continue
        rel = path.relative_to(cad_dir)
        files.append(CadFile(rel.with_suffix("").as_posix(), path.resolve(), rel.as_posix()))
    ids = [f.object_id for f in files]
    dupes = sorted({i for i in ids if ids.count(i) > 1})
    if dupes:
        raise MeshError(
            f"{cad_dir}: several files share the object id(s) {', '.join(dupes)} "
            "(same name, different suffix); rename or remove all but one"
        )
    return files


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def load_mesh(path: Path) -> Mesh:
    """Load a CAD file as one triangle mesh in the file's own frame and units.

    Raises MeshError naming the file and the reason for every mesh that cannot be rendered.
    """
    import trimesh  # imported here: loading trimesh costs time that --help should not pay

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in UNSUPPORTED_SUFFIXES:
        raise MeshError(f"{path}: unknown format {suffix}; convert it to obj, ply, stl, off or glb")
    try:
        loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise MeshError(f"{path}: unreadable mesh ({type(exc).__name__}: {exc}); "
                        "check that the file is a valid mesh of its format") from None
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64)
    return validate_mesh(path, vertices, faces)


def validate_mesh(path: Path, vertices: np.ndarray, faces: np.ndarray) -> Mesh:
    """Check vertices (V, 3) and faces (F, 3); drop faces of zero area, refuse the rest."""
    if len(vertices) == 0 or len(faces) == 0:
        raise MeshError(f"{path}: empty mesh (no faces); export the model with its surfaces")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError(f"{path}: faces are not triangles; triangulate the model")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError(f"{path}: faces index missing vertices; re-export the model")
    used = vertices[np.unique(faces)]
    if not np.isfinite(used).all():
        raise MeshError(f"{path}: NaN or infinite vertex coordinates; repair the model")
    extent = used.max(axis=0) - used.min(axis=0)
    if float(extent.max()) <= 0.0:
        raise MeshError(f"{path}: zero extent (all vertices coincide); repair the model")
    tri = vertices[faces]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    keep = area2 > 1e-12 * float(extent.max()) ** 2
    if not keep.any():
        raise MeshError(f"{path}: only degenerate faces (zero area); repair the model")
    if not keep.all():
        log.debug("%s: dropped %d degenerate faces", path, int((~keep).sum()))
    return Mesh(vertices, faces[keep], np.stack([used.min(axis=0), used.max(axis=0)]))


def weld(vertices: np.ndarray, faces: np.ndarray,
         tolerance: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """The mesh (V, 3), (F, 3) with the vertices that coincide, within tolerance times its
    largest extent, merged into one (the first of each, in their original order), unused
    vertices dropped and faces that merging made degenerate removed: (V', 3), (F', 3).
    Many CAD exports (OBJ files with a normal or texture coordinate a corner, like
    Pix3D's) repeat a vertex for every face that meets there, so that no two faces share
    an edge: quadric decimation then shrinks each face on its own (a chair kept 13% of its
    area at 2000 faces) and every edge reads as an open border, a contour. Welded, faces
    share their edges again."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) == 0:
        return vertices[:0], faces
    used = np.unique(faces)
    extent = float(np.ptp(vertices[used], axis=0).max()) or 1.0
    cells = np.round(vertices[used] / (tolerance * extent)).astype(np.int64)
    _, first, inverse = np.unique(cells, axis=0, return_index=True, return_inverse=True)
    # The merged vertices in their original order, not np.unique's sorted order: a
    # mesh that needs no welding comes back as it was, and so does every pose estimated
    # with it (a reordered mesh decimates into other, equally good, faces).
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    remap = np.zeros(int(faces.max()) + 1, dtype=np.int64)
    remap[used] = rank[inverse.reshape(-1)]
    welded = remap[faces]
    keep = ((welded[:, 0] != welded[:, 1]) & (welded[:, 1] != welded[:, 2])
            & (welded[:, 2] != welded[:, 0]))
    return vertices[used][first[order]], welded[keep]


def decimate(vertices: np.ndarray, faces: np.ndarray,
             max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """A mesh (P, 3), (F, 3) decimated by quadric error to at most max_faces (unchanged where
    it has no more), welded first (weld). Unlike vertex clustering it keeps a closed surface
    closed and manifold: edges shared by three faces, or by one, would read as contours."""
    if len(faces) <= max_faces:
        return vertices, faces
    import trimesh

    vertices, faces = weld(vertices, faces)

    simple = trimesh.Trimesh(vertices, faces, process=False).simplify_quadric_decimation(
        face_count=max_faces)
    return np.asarray(simple.vertices), np.asarray(simple.faces)
