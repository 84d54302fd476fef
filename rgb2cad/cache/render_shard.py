"""Render shards: one HDF5 file per object holding its depth renders (docs/formats.md)."""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from rgb2cad.cache.atomic import temporary_name

FORMAT_VERSION = 1
REQUIRED_DATASETS = ("depth", "K", "cam_from_obj", "azimuth", "elevation", "distance")
REQUIRED_ATTRS = ("object_id", "mesh_path", "mesh_sha256", "format_version", "render_config",
                  "blender_version", "cache_key")


def cache_key(mesh_sha256: str, render_config_json: str) -> str:
    """Content address of a shard: the mesh bytes, the render config and the format version."""
    text = f"rgb2cad-render-shard/{FORMAT_VERSION}\n{mesh_sha256}\n{render_config_json}"
    return hashlib.sha256(text.encode()).hexdigest()[:24]


@dataclass(frozen=True)
class ShardMeta:
    object_id: str
    mesh_path: str  # relative to the CAD folder
    mesh_sha256: str
    render_config: str  # canonical JSON of RenderConfig
    blender_version: str

    @property
    def cache_key(self) -> str:
        return cache_key(self.mesh_sha256, self.render_config)


class RenderShardWriter:
    """Writes a shard view by view while rendering goes on; the file appears under its final
    name only after `finish`, so an interrupted writer leaves nothing that looks complete.

        with RenderShardWriter(path, num_views, height, width) as writer:
            writer.write_view(i, depth)  # (H, W) float32, any order
            writer.finish(meta, K, cam_from_obj, azimuth, elevation, distance)
    """

    def __init__(self, path: Path, num_views: int, height: int, width: int):
        self.path = Path(path)
        self.num_views = num_views
        self._shape = (height, width)
        self._written = np.zeros(num_views, dtype=bool)
        self._finished = False

    def __enter__(self) -> RenderShardWriter:
        self._tmp = temporary_name(self.path)
        self._file = h5py.File(self._tmp, "w")
        # One chunk per view: readers fetch single views; fletcher32 makes a corrupted chunk
        # fail loudly on read; lzf is fast and shrinks the zero background about ten-fold.
        self._depth = self._file.create_dataset(
            "depth", shape=(self.num_views, *self._shape), dtype=np.float32,
            chunks=(1, *self._shape), compression="lzf", shuffle=True, fletcher32=True)
        return self

    def write_view(self, index: int, depth: np.ndarray) -> None:
        if depth.shape != self._shape:
            raise ValueError(f"view {index} is {depth.shape}, expected {self._shape}")
        self._depth[index] = depth
        self._written[index] = True

    def finish(self, meta: ShardMeta, K: np.ndarray, cam_from_obj: np.ndarray,
               azimuth: np.ndarray, elevation: np.ndarray, distance: np.ndarray) -> None:
        """Write poses and attributes; the shard is complete once the `with` block ends.

        Args:
            K: (3, 3) intrinsics, OpenCV pixel convention (docs/conventions.md).
            cam_from_obj: (N, 4, 4) OpenCV camera from the CAD file's frame.
            azimuth, elevation: (N,) radians; distance: (N,) CAD units.
        """
        n = self.num_views
        if not self._written.all():
            raise ValueError(f"only {int(self._written.sum())} of {n} views were written")
        if cam_from_obj.shape != (n, 4, 4) or not len(azimuth) == len(elevation) == len(
                distance) == n:
            raise ValueError("shard arrays disagree on the number of views")
        f = self._file
        f.create_dataset("K", data=np.asarray(K, dtype=np.float64))
        f.create_dataset("cam_from_obj", data=np.asarray(cam_from_obj, dtype=np.float64))
        f.create_dataset("azimuth", data=np.asarray(azimuth, dtype=np.float64))
        f.create_dataset("elevation", data=np.asarray(elevation, dtype=np.float64))
        f.create_dataset("distance", data=np.asarray(distance, dtype=np.float64))
        f.attrs["object_id"] = meta.object_id
        f.attrs["mesh_path"] = meta.mesh_path
        f.attrs["mesh_sha256"] = meta.mesh_sha256
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["render_config"] = meta.render_config
        f.attrs["blender_version"] = meta.blender_version
        f.attrs["cache_key"] = meta.cache_key
        self._finished = True

    def __exit__(self, exc_type, exc, tb) -> None:
        self._file.close()
        if exc_type is None and self._finished:
            os.replace(self._tmp, self.path)
            return
        self._tmp.unlink(missing_ok=True)
        if exc_type is None:
            raise RuntimeError(f"{self.path}: shard writer closed before finish()")


def check_render_shard(path: Path, expected_key: str | None = None) -> str | None:
    """Why the shard at `path` is unusable, or None when it is complete.

    Cheap enough to run on every shard of a cache at each run: opens the file (HDF5 refuses a
    truncated one), checks names, shapes and the key, and reads the last view, whose checksum
    HDF5 verifies.
    """
    path = Path(path)
    if not path.is_file():
        return "missing"
    try:
        with h5py.File(path, "r") as f:
            missing = [d for d in REQUIRED_DATASETS if d not in f]
            missing += [a for a in REQUIRED_ATTRS if a not in f.attrs]
            if missing:
                return f"incomplete (missing {', '.join(missing)})"
            if int(f.attrs["format_version"]) != FORMAT_VERSION:
                return f"format version {f.attrs['format_version']} (expected {FORMAT_VERSION})"
            if expected_key is not None and f.attrs["cache_key"] != expected_key:
                return "cache key does not match its mesh and render config"
            n = f["depth"].shape[0]
            if n == 0 or f["cam_from_obj"].shape != (n, 4, 4) or f["K"].shape != (3, 3):
                return "inconsistent shapes"
            if any(f[d].shape != (n,) for d in ("azimuth", "elevation", "distance")):
                return "inconsistent shapes"
            f["depth"][n - 1]
    except Exception as exc:  # h5py raises OSError, KeyError, RuntimeError for damaged files
        return f"unreadable ({type(exc).__name__}: {str(exc).splitlines()[0][:120]})"
    return None


class RenderShard:
    """Lazy reader of one shard; use as a context manager. Nothing is loaded until asked."""

    def __init__(self, path: Path):
        self.path = Path(path)
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as exc:
            raise OSError(f"{self.path}: cannot open render shard ({exc}); "
                          "run `rgb2cad render` again to rebuild it") from None

    def __enter__(self) -> RenderShard:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._file.close()

    @property
    def object_id(self) -> str:
        return str(self._file.attrs["object_id"])

    @property
    def num_views(self) -> int:
        return int(self._file["depth"].shape[0])

    @property
    def K(self) -> np.ndarray:
        return self._file["K"][()]

    @property
    def render_config(self) -> dict:
        return json.loads(self._file.attrs["render_config"])

    def attrs(self) -> dict:
        return {k: (v.item() if hasattr(v, "item") else v) for k, v in self._file.attrs.items()}

    def depth(self, index: int) -> np.ndarray:
        """(H, W) float32 z-depth of one view."""
        return self._file["depth"][index]

    def array(self, name: str) -> np.ndarray:
        """A whole small dataset: cam_from_obj (N,4,4), azimuth, elevation, distance (N,)."""
        return self._file[name][()]
