"""Descriptor repositories: one HDF5 file for a catalogue, a group per object (docs/formats.md).

    /<object_id>/descriptors  (M, D) float16  unit descriptors of branch A keypoints
    /<object_id>/xyz          (M, 3) float32  their 3D points, CAD frame and units
    /<object_id>/view         (M,)   int16    which repository view each came from
    /<object_id>/score        (M,)   float32  keypoint probability
    /<object_id>/view_cam_from_obj (V, 4, 4) float64   the repository views' poses
    /<object_id>/view_K       (3, 3) float64
    /<object_id>/view_global  (V, G) float32  global descriptors of the views (template baseline)
    /<object_id>/outline_vertices (P, 3) float32, outline_faces (F, 3) int32: mesh for overlays
Object ids with '/' become nested groups. File attributes name the model run.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

REPOSITORY_FORMAT = "rgb2cad-repository/1"
PER_OBJECT = ("descriptors", "xyz", "view", "score", "view_cam_from_obj", "view_K",
              "view_global", "outline_vertices", "outline_faces")


@dataclass
class ObjectRepository:
    object_id: str
    descriptors: np.ndarray  # (M, D) float32 (stored as float16)
    xyz: np.ndarray  # (M, 3)
    view: np.ndarray  # (M,)
    score: np.ndarray  # (M,)
    view_cam_from_obj: np.ndarray  # (V, 4, 4)
    view_K: np.ndarray  # (3, 3)
    view_global: np.ndarray  # (V, G)
    outline_vertices: np.ndarray  # (P, 3)
    outline_faces: np.ndarray  # (F, 3)
    size: float  # bounding-box diagonal, CAD units
    up_axis: str


def write_object(path: Path, repo: ObjectRepository, file_attrs: dict) -> None:
    """Add or replace one object's group. The group is written under a temporary name and
    renamed, so an interrupted export never leaves a group that looks complete."""
    with h5py.File(path, "a") as f:
        for key, value in file_attrs.items():
            f.attrs[key] = value
        f.attrs["format"] = REPOSITORY_FORMAT
        tmp_name = f"__partial__/{repo.object_id}"
        if tmp_name in f:
            del f[tmp_name]
        g = f.require_group(tmp_name)
        g.create_dataset("descriptors", data=repo.descriptors.astype(np.float16))
        g.create_dataset("xyz", data=repo.xyz.astype(np.float32))
        g.create_dataset("view", data=repo.view.astype(np.int16))
        g.create_dataset("score", data=repo.score.astype(np.float32))
        g.create_dataset("view_cam_from_obj", data=repo.view_cam_from_obj.astype(np.float64))
        g.create_dataset("view_K", data=repo.view_K.astype(np.float64))
        g.create_dataset("view_global", data=repo.view_global.astype(np.float32))
        g.create_dataset("outline_vertices", data=repo.outline_vertices.astype(np.float32))
        g.create_dataset("outline_faces", data=repo.outline_faces.astype(np.int32))
        g.attrs["object_id"] = repo.object_id
        g.attrs["size"] = repo.size
        g.attrs["up_axis"] = repo.up_axis
        g.attrs["complete"] = True
        if repo.object_id in f:
            del f[repo.object_id]
        parent = repo.object_id.rsplit("/", 1)[0] if "/" in repo.object_id else None
        if parent:
            f.require_group(parent)
        f.move(tmp_name, repo.object_id)
        if "__partial__" in f and len(f["__partial__"]) == 0:
            del f["__partial__"]


def _object_groups(f: h5py.File) -> dict[str, h5py.Group]:
    found = {}

    def visit(name, obj):
        if isinstance(obj, h5py.Group) and obj.attrs.get("complete") and \
                not name.startswith("__partial__"):
            found[str(obj.attrs["object_id"])] = obj

    f.visititems(visit)
    return found


def list_objects(path: Path) -> list[str]:
    """Object ids with a complete group, sorted."""
    if not Path(path).is_file():
        return []
    with h5py.File(path, "r") as f:
        return sorted(_object_groups(f))


def read_attrs(path: Path) -> dict:
    with h5py.File(path, "r") as f:
        return {k: (v.item() if hasattr(v, "item") else v) for k, v in f.attrs.items()}


def read_repository(path: Path, object_ids: list[str] | None = None) -> dict[str, ObjectRepository]:
    """Load objects (all by default) into memory; descriptors as float32."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no repository; build one with `rgb2cad export`")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise OSError(f"{path}: cannot open repository ({exc}); export it again") from None
    with f:
        if f.attrs.get("format") != REPOSITORY_FORMAT:
            raise ValueError(f"{path}: not an rgb2cad descriptor repository; "
                             "build one with `rgb2cad export`")
        groups = _object_groups(f)
        wanted = object_ids if object_ids is not None else sorted(groups)
        unknown = [o for o in wanted if o not in groups]
        if unknown:
            raise KeyError(f"{path}: unknown object id {unknown[0]!r}; the repository holds "
                           f"{', '.join(sorted(groups)[:10])}{' ...' if len(groups) > 10 else ''}")
        out = {}
        for oid in wanted:
            g = groups[oid]
            arrays = {name: g[name][()] for name in PER_OBJECT}
            arrays["descriptors"] = arrays["descriptors"].astype(np.float32)
            out[oid] = ObjectRepository(oid, **arrays, size=float(g.attrs["size"]),
                                        up_axis=str(g.attrs["up_axis"]))
        return out
