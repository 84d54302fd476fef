"""Descriptor repositories: one HDF5 file for a catalogue, a group per object (docs/formats.md).

    /<object_id>/descriptors  (M, D) float16  unit descriptors of branch A keypoints
    /<object_id>/xyz          (M, 3) float32  their 3D points, CAD frame and units
    /<object_id>/view         (M,)   int16    which repository view each came from
    /<object_id>/score        (M,)   float32  keypoint probability
    /<object_id>/view_cam_from_obj (V, 4, 4) float64   the repository views' poses
    /<object_id>/view_K       (3, 3) float64
    /<object_id>/view_global  (V, G) float32  global descriptors of the views (template baseline)
    /<object_id>/outline_vertices (P, 3) float32, outline_faces (F, 3) int32: mesh for overlays
    /<object_id>/derived/<name>/<array>  what estimation derives from the outline mesh once
                              (coarse meshes, edges, edge templates), computed at export;
                              the group's attribute `format` versions it (DERIVED_FORMAT)
Object ids with '/' become nested groups. File attributes name the model run.

Export writes each finished object to a part file of its own (REPO.h5.parts/) and then
merges the parts into a new repository file that replaces the old one: the repository is
never written in place, so a kill at any moment leaves it as it was.
"""

from __future__ import annotations

import io
import logging
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote

import h5py
import numpy as np

from rgb2cad.cache.atomic import (
    WriteError,
    atomic_path,
    remove_dead_temporaries,
    write_bytes_atomic,
)
from rgb2cad.cache.lock import file_lock

log = logging.getLogger(__name__)

REPOSITORY_FORMAT = "rgb2cad-repository/1"
# The derived group's own version: a reader of another version ignores the group (and
# estimation computes what it needs), so a repository stays readable when it changes.
DERIVED_FORMAT = "rgb2cad-derived/1"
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
    # name -> arrays of what estimation derives from the outline mesh (pipeline.estimate.
    # outline names and decodes them); empty where the repository holds none.
    derived: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    # geometry.silhouette.mesh_winding of the outline where estimation has measured it (1 or
    # -1: closed, its rasters draw front faces only); 0: unknown or open. Not stored.
    outline_winding: int = 0


def parts_dir(path: Path) -> Path:
    """The folder beside a repository where export puts each finished object
    (REPO.h5.parts/) until merge_parts folds them into the repository."""
    path = Path(path)
    return path.with_name(path.name + ".parts")


def _part_path(path: Path, object_id: str) -> Path:
    return parts_dir(path) / f"{quote(object_id, safe='')}.h5"


def write_object(path: Path, repo: ObjectRepository, file_attrs: dict) -> Path:
    """Write one object as a part of the repository at `path` (parts_dir), under a temporary
    name renamed when complete: a killed export leaves finished parts and no half-written
    one, and never touches the repository itself. Returns the part's path; OSError naming
    it where it cannot be written (a full disk)."""
    part = _part_path(path, repo.object_id)
    part.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    with h5py.File(buffer, "w") as f:
        _write_attrs(f, file_attrs)
        _write_group(f.require_group(repo.object_id), repo)
    write_bytes_atomic(part, buffer.getvalue(), "free disk space and run `rgb2cad export` "
                       "again")
    return part


def _write_attrs(f: h5py.File, file_attrs: dict) -> None:
    for key, value in file_attrs.items():
        f.attrs[key] = value
    f.attrs["format"] = REPOSITORY_FORMAT


def _write_group(g: h5py.Group, repo: ObjectRepository) -> None:
    g.create_dataset("descriptors", data=repo.descriptors.astype(np.float16))
    g.create_dataset("xyz", data=repo.xyz.astype(np.float32))
    g.create_dataset("view", data=repo.view.astype(np.int16))
    g.create_dataset("score", data=repo.score.astype(np.float32))
    g.create_dataset("view_cam_from_obj", data=repo.view_cam_from_obj.astype(np.float64))
    g.create_dataset("view_K", data=repo.view_K.astype(np.float64))
    g.create_dataset("view_global", data=repo.view_global.astype(np.float32))
    g.create_dataset("outline_vertices", data=repo.outline_vertices.astype(np.float32))
    g.create_dataset("outline_faces", data=repo.outline_faces.astype(np.int32))
    if repo.derived:
        derived = g.create_group("derived")
        derived.attrs["format"] = DERIVED_FORMAT
        for name, arrays in sorted(repo.derived.items()):
            entry = derived.create_group(name)
            for key, value in sorted(arrays.items()):
                entry.create_dataset(key, data=np.asarray(value))
    g.attrs["object_id"] = repo.object_id
    g.attrs["size"] = repo.size
    g.attrs["up_axis"] = repo.up_axis
    g.attrs["complete"] = True


def merge_parts(path: Path, on_wait=None) -> list[str]:
    """Fold the finished parts (write_object) into the repository at `path`: a new file
    with the repository's objects and the parts' (a part replaces an object of the same id),
    renamed onto `path`, then the parts removed. One merge at a time (REPO.h5.lock; a
    second waits, telling `on_wait` who holds it); a reader sees the old file or the new.
    Parts of another model than the newest part's are left out with a warning. Returns the
    object ids merged; OSError naming the file where it cannot be written."""
    path = Path(path)
    with file_lock(path.with_name(path.name + ".lock"), "rgb2cad export", True, on_wait):
        parts = sorted(parts_dir(path).glob("*.h5"), key=lambda p: p.stat().st_mtime)
        if not parts:
            return []
        remove_dead_temporaries(path.parent, f"{path.name}.tmp-*")  # of killed merges
        remove_dead_temporaries(parts_dir(path), "*.tmp-*")  # of killed exports
        attrs = _file_attrs(parts[-1])
        kept = []
        for part in parts:
            if _file_attrs(part).get("model_sha256") != attrs.get("model_sha256"):
                log.warning("%s: exported with another model; left out", part)
            else:
                kept.append(part)
        merged = _write_merged(path, attrs, ([path] if path.is_file() else []) + kept,
                               f"the finished objects wait in {parts_dir(path)}: free disk "
                               "space and run `rgb2cad export` again")
        for part in parts:
            part.unlink(missing_ok=True)
        return [oid for oid, source in merged.items() if source != path]


def merge_repositories(path: Path, sources: list[Path]) -> list[str]:
    """Write the repository at `path` holding the objects of the repositories `sources`
    (later ones win an object id they share), exported with one model: the file one export
    of all their objects writes. Returns the object ids; ValueError naming the file exported
    with another model, OSError naming one that cannot be read or written."""
    path = Path(path)
    sources = [Path(s) for s in sources]
    with file_lock(path.with_name(path.name + ".lock"), "rgb2cad merge", True):
        attrs = None
        for source in sources:
            with _open_repository(source) as f:
                found = dict(f.attrs)
            if attrs is None:
                attrs = found
            elif found.get("model_sha256") != attrs.get("model_sha256"):
                raise ValueError(f"{source}: exported with another model than {sources[0]} "
                                 f"({found.get('model_path')}); merge the repositories of "
                                 "one model, or export it again with that model")
        if attrs is None:
            raise ValueError("no repository to merge")
        path.parent.mkdir(parents=True, exist_ok=True)
        return sorted(_write_merged(path, attrs, sources, "free disk space and merge again"))


def _file_attrs(path: Path) -> dict:
    with h5py.File(path, "r") as f:
        return dict(f.attrs)


def _write_merged(path: Path, attrs: dict, sources: list[Path], fix: str) -> dict[str, Path]:
    """Write `path` (through a temporary file, renamed) with `attrs` and the complete object
    groups of `sources`, later sources winning, in object-id order: the bytes depend on
    what is merged, not on the order the objects were exported in. Returns object id ->
    the source it came from."""
    winners: dict[str, Path] = {}
    for source in sources:
        with h5py.File(source, "r") as f:
            winners.update({oid: source for oid in _object_groups(f)})
    try:  # on disk, not in memory: a catalogue of thousands of objects outgrows the memory
        with atomic_path(path) as tmp, h5py.File(tmp, "w") as out:
            _write_attrs(out, {k: v for k, v in attrs.items() if k != "format"})
            open_file, handle, groups = None, None, {}
            for oid in sorted(winners):
                if winners[oid] != open_file:  # one file open at a time, of thousands
                    if handle is not None:
                        handle.close()
                    open_file, handle = winners[oid], h5py.File(winners[oid], "r")
                    groups = _object_groups(handle)
                _copy_group(groups[oid], out, oid)
            if handle is not None:
                handle.close()
    except OSError as exc:
        raise WriteError(f"{path}: cannot write ({exc}); {fix}") from None
    return winners


def _copy_group(g: h5py.Group, out: h5py.File, object_id: str) -> None:
    if object_id in out:
        del out[object_id]
    if "/" in object_id:
        out.require_group(object_id.rsplit("/", 1)[0])
    out.copy(g, object_id)


def _object_groups(f: h5py.File) -> dict[str, h5py.Group]:
    found = {}

    def visit(name, obj):
        if isinstance(obj, h5py.Group) and obj.attrs.get("complete") and \
                not name.startswith("__partial__"):
            found[str(obj.attrs["object_id"])] = obj

    f.visititems(visit)
    return found


def list_objects(path: Path) -> list[str]:
    """Object ids with a complete group in the repository or in its unmerged parts, sorted."""
    found = set()
    files = [Path(path)] if Path(path).is_file() else []
    for name in files + sorted(parts_dir(path).glob("*.h5")):
        with h5py.File(name, "r") as f:
            found.update(_object_groups(f))
    return sorted(found)


def _open_repository(path: Path) -> h5py.File:
    """The repository at `path` open for reading; OSError (damaged) or ValueError (another
    tool's file, another format version) naming the file and the fix."""
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        reason = str(exc).split(" (", 1)[0]
        raise OSError(f"{path}: cannot open repository ({reason}); export it again") from None
    found = f.attrs.get("format")
    if found != REPOSITORY_FORMAT:
        f.close()
        if isinstance(found, str) and found.startswith(REPOSITORY_FORMAT.split("/")[0] + "/"):
            raise ValueError(f"{path}: a repository of format {found}, and this rgb2cad reads "
                             f"{REPOSITORY_FORMAT}; export it again (`rgb2cad export --force`)")
        raise ValueError(f"{path}: not an rgb2cad descriptor repository; build one with "
                         "`rgb2cad export`")
    return f


def read_attrs(path: Path) -> dict:
    """The repository's file attributes (the model it was exported with, the settings)."""
    with _open_repository(path) as f:
        return {k: (v.item() if hasattr(v, "item") else v) for k, v in f.attrs.items()}


def iter_descriptors(path: Path, object_ids: list[str]):
    """(object id, (M, D) float32 descriptors) of each object in turn, the file opened once:
    a catalogue's descriptors without holding them all."""
    with _open_repository(path) as f:
        groups = _object_groups(f)
        for oid in object_ids:
            yield oid, groups[oid]["descriptors"][()].astype(np.float32)


def read_repository(path: Path, object_ids: list[str] | None = None) -> dict[str, ObjectRepository]:
    """Load objects (all by default) into memory; descriptors as float32."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no repository; build one with `rgb2cad export`")
    with _open_repository(path) as f:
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
                                        up_axis=str(g.attrs["up_axis"]),
                                        derived=_read_derived(g))
        return out


def _read_derived(g: h5py.Group) -> dict[str, dict[str, np.ndarray]]:
    """An object group's derived arrays; none where it has no derived group or one of
    another DERIVED_FORMAT (an older or newer rgb2cad's: estimation computes them)."""
    derived = g.get("derived")
    if derived is None or derived.attrs.get("format") != DERIVED_FORMAT:
        return {}
    return {name: {key: entry[key][()] for key in entry} for name, entry in derived.items()}
