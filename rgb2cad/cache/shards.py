"""View shards: one HDF5 file per object and kind of render (docs/formats.md).

Two kinds share one layout discipline:
- `depth` (render cache `shards/`): the depth grid, per view `depth`; also `azimuth`,
  `elevation`, `distance`.
- `rgbd` (render cache `rgbd/`): colour renders with randomised appearance and their aligned
  object depth, per view `rgb` and `depth`.
Both hold `K` and `cam_from_obj` and the attributes in `REQUIRED_ATTRS`.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from rgb2cad.cache.atomic import write_bytes_atomic

FORMAT_VERSION = 1


@dataclass(frozen=True)
class ShardKind:
    name: str
    key_prefix: str
    per_view: dict  # dataset name -> (trailing shape after (H, W), dtype)
    arrays: tuple[str, ...]  # datasets written once, at finish
    config_attr: str
    per_view_K: bool = False  # K is (N, 3, 3), one per view, instead of (3, 3)


DEPTH = ShardKind("depth", "rgb2cad-render-shard", {"depth": ((), np.float32)},
                  ("K", "cam_from_obj", "azimuth", "elevation", "distance"), "render_config")
RGBD = ShardKind("rgbd", "rgb2cad-rgbd-shard",
                 {"rgb": ((3,), np.uint8), "depth": ((), np.float32)},
                 ("K", "cam_from_obj"), "rgbd_config")
# Real photos with the CAD model's depth rendered at their annotated poses (Pix3D training
# pairs): each view is a square crop of its photo, with its own intrinsics.
PAIRS = ShardKind("pairs", "rgb2cad-pairs-shard",
                  {"rgb": ((3,), np.uint8), "depth": ((), np.float32)},
                  ("K", "cam_from_obj"), "pairs_config", per_view_K=True)
KINDS = {kind.name: kind for kind in (DEPTH, RGBD, PAIRS)}
COMMON_ATTRS = ("kind", "object_id", "mesh_path", "mesh_sha256", "format_version",
                "blender_version", "cache_key")


def cache_key(mesh_sha256: str, config_json: str, kind: ShardKind = DEPTH) -> str:
    """Content address of a shard: mesh bytes, settings, kind and format version."""
    text = f"{kind.key_prefix}/{FORMAT_VERSION}\n{mesh_sha256}\n{config_json}"
    return hashlib.sha256(text.encode()).hexdigest()[:24]


@dataclass(frozen=True)
class ShardMeta:
    kind: ShardKind
    object_id: str
    mesh_path: str  # relative to the CAD folder
    mesh_sha256: str
    config_json: str  # canonical JSON of the config that made it
    blender_version: str

    @property
    def cache_key(self) -> str:
        return cache_key(self.mesh_sha256, self.config_json, self.kind)


class ShardWriter:
    """Writes a shard view by view while rendering goes on; the file appears under its final
    name only after `finish`, so an interrupted writer leaves nothing that looks complete.

        with ShardWriter(path, DEPTH, num_views, height, width) as writer:
            writer.write_view(i, depth=depth)  # (H, W) float32, any order
            writer.finish(meta, K=K, cam_from_obj=poses, azimuth=..., ...)
    """

    def __init__(self, path: Path, kind: ShardKind, num_views: int, height: int, width: int):
        self.path = Path(path)
        self.kind = kind
        self.num_views = num_views
        self._hw = (height, width)
        self._written = np.zeros(num_views, dtype=bool)
        self._finished = False

    def __enter__(self) -> ShardWriter:
        # Built in memory and written in one go at the end: a full disk is then one clean
        # WriteError, not HDF5 failing half-way through its own writes.
        self._buffer = io.BytesIO()
        self._file = h5py.File(self._buffer, "w")
        self._views = {}
        for name, (trailing, dtype) in self.kind.per_view.items():
            shape = (*self._hw, *trailing)
            # One chunk per view: readers fetch single views; fletcher32 makes a corrupted
            # chunk fail loudly on read; deflate at level 1 shrinks the zero background ten-fold
            # as fast as lzf, and unlike lzf (whose hash table starts uninitialised) writes
            # the same bytes for the same views, so shards merged from share jobs are
            # byte-for-byte those of one job.
            self._views[name] = self._file.create_dataset(
                name, shape=(self.num_views, *shape), dtype=dtype, chunks=(1, *shape),
                compression="gzip", compression_opts=1, shuffle=True, fletcher32=True)
        return self

    def write_view(self, index: int, **arrays: np.ndarray) -> None:
        for name, dset in self._views.items():
            if arrays[name].shape != dset.shape[1:]:
                raise ValueError(f"view {index} {name} is {arrays[name].shape}, "
                                 f"expected {dset.shape[1:]}")
            dset[index] = arrays[name]
        self._written[index] = True

    def finish(self, meta: ShardMeta, **arrays: np.ndarray) -> None:
        """Write the per-shard arrays (`kind.arrays`, float64) and the attributes.

        K: (3, 3) OpenCV pixel convention; cam_from_obj: (N, 4, 4); azimuth, elevation: (N,)
        radians; distance: (N,) CAD units (docs/conventions.md).
        """
        n = self.num_views
        if not self._written.all():
            raise ValueError(f"only {int(self._written.sum())} of {n} views were written")
        for name in self.kind.arrays:
            data = np.asarray(arrays[name], dtype=np.float64)
            if (name != "K" or self.kind.per_view_K) and len(data) != n:
                raise ValueError(f"{name} has {len(data)} rows for {n} views")
            self._file.create_dataset(name, data=data)
        attrs = self._file.attrs
        attrs["kind"] = self.kind.name
        attrs["object_id"] = meta.object_id
        attrs["mesh_path"] = meta.mesh_path
        attrs["mesh_sha256"] = meta.mesh_sha256
        attrs["format_version"] = FORMAT_VERSION
        attrs[self.kind.config_attr] = meta.config_json
        attrs["blender_version"] = meta.blender_version
        attrs["cache_key"] = meta.cache_key
        self._finished = True

    def __exit__(self, exc_type, exc, tb) -> None:
        self._file.close()
        if exc_type is None and self._finished:
            write_bytes_atomic(self.path, self._buffer.getvalue(),
                               "free disk space and run `rgb2cad render` again")
            return
        if exc_type is None:
            raise RuntimeError(f"{self.path}: shard writer closed before finish()")


def check_shard(path: Path, kind: ShardKind = DEPTH, expected_key: str | None = None) -> str | None:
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
            needed = (*kind.per_view, *kind.arrays)
            missing = [d for d in needed if d not in f]
            missing += [a for a in (*COMMON_ATTRS, kind.config_attr) if a not in f.attrs]
            if missing:
                return f"incomplete (missing {', '.join(missing)})"
            if f.attrs["kind"] != kind.name:
                return f"a {f.attrs['kind']} shard where a {kind.name} shard belongs"
            if int(f.attrs["format_version"]) != FORMAT_VERSION:
                return f"format version {f.attrs['format_version']} (expected {FORMAT_VERSION})"
            if expected_key is not None and f.attrs["cache_key"] != expected_key:
                return "cache key does not match its mesh and settings"
            n = f[next(iter(kind.per_view))].shape[0]
            k_shape = (n, 3, 3) if kind.per_view_K else (3, 3)
            shapes_ok = n > 0 and f["K"].shape == k_shape and f["cam_from_obj"].shape == (n, 4, 4)
            shapes_ok &= all(f[d].shape[0] == n for d in (*kind.per_view, *kind.arrays[2:]))
            if not shapes_ok:
                return "inconsistent shapes"
            for name in kind.per_view:
                f[name][n - 1]
    except Exception as exc:  # h5py raises OSError, KeyError, RuntimeError for damaged files
        return f"unreadable ({type(exc).__name__}: {str(exc).splitlines()[0][:120]})"
    return None


class Shard:
    """Lazy reader of one shard (either kind); use as a context manager."""

    def __init__(self, path: Path):
        self.path = Path(path)
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as exc:
            raise OSError(f"{self.path}: cannot open shard ({str(exc).split(' (', 1)[0]}); "
                          "run `rgb2cad render` again to rebuild it") from None
        kind, version = self._file.attrs.get("kind"), self._file.attrs.get("format_version")
        if kind not in KINDS or version is None:
            self._file.close()
            raise ValueError(f"{self.path}: not an rgb2cad shard (another tool's HDF5 file?); "
                             "remove it and run `rgb2cad render` again")
        if int(version) != FORMAT_VERSION:
            self._file.close()
            raise ValueError(f"{self.path}: a shard of format version {int(version)}, and this "
                             f"rgb2cad reads {FORMAT_VERSION}; run `rgb2cad render` again")
        self.kind = KINDS[str(kind)]

    def __enter__(self) -> Shard:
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
        """(3, 3); (N, 3, 3) for pairs shards, whose views each have their own."""
        return self._file["K"][()]

    @property
    def config(self) -> dict:
        return json.loads(self._file.attrs[self.kind.config_attr])

    def attrs(self) -> dict:
        return {k: (v.item() if hasattr(v, "item") else v) for k, v in self._file.attrs.items()}

    def depth(self, index: int) -> np.ndarray:
        """(H, W) float32 z-depth of one view."""
        return self._file["depth"][index]

    def rgb(self, index: int) -> np.ndarray:
        """(H, W, 3) uint8 colour of one view (rgbd shards)."""
        return self._file["rgb"][index]

    def array(self, name: str) -> np.ndarray:
        """A whole small dataset: cam_from_obj (N,4,4), azimuth, elevation, distance (N,)."""
        return self._file[name][()]
