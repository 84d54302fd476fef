"""The render cache's index.json: which shard holds which object (docs/formats.md)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from rgb2cad.cache.atomic import write_text_atomic
from rgb2cad.cache.lock import file_lock
from rgb2cad.cache.shards import FORMAT_VERSION

INDEX_NAME = "index.json"
# Each `render --shard I/N` writes its own share's index here (index.d/I-of-N.json); the
# cache's index.json is rebuilt from them as each share finishes.
SHARE_INDEX_DIR = "index.d"


@dataclass(frozen=True)
class CacheEntry:
    object_id: str
    shard_path: Path  # absolute; the depth grid
    mesh_path: str  # relative to the CAD folder the cache was rendered from
    num_views: int
    rgbd_path: Path | None = None  # absolute; colour views, when rendered


def write_render_index(cache_dir: Path, render_config_json: str, cad_dir: Path,
                       objects: dict[str, dict], failed: dict[str, str],
                       name: str = INDEX_NAME) -> None:
    """Write cache_dir/name (index.json) atomically. `objects` maps object id to its entry
    (shard, mesh_path, mesh_sha256, num_views); `failed` maps object id to the reason it has
    no shard."""
    index = {
        "format_version": FORMAT_VERSION,
        "cad_dir": str(cad_dir),
        "render_config": json.loads(render_config_json),
        "objects": dict(sorted(objects.items())),
        "failed": dict(sorted(failed.items())),
    }
    write_index_file(Path(cache_dir) / name, index)


def write_index_file(path: Path, index: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(index, indent=1) + "\n")


def read_index_file(path: Path) -> dict:
    """The parsed index at `path`; ValueError naming it where it is damaged."""
    try:
        index = json.loads(Path(path).read_text())
        missing = [k for k in ("objects", "failed", "render_config") if k not in index]
        if missing:
            raise KeyError(", ".join(missing))
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: damaged index ({exc}); render that cache again") from None
    return index


def union_indexes(indexes: list[tuple[Path, dict]]) -> dict:
    """One index holding the objects of all (path, index) pairs, as one render of their
    union writes it. An object rendered anywhere is not failed. ValueError naming the files
    where the render settings differ, or one object id has two different meshes."""
    if not indexes:
        raise ValueError("no render index to merge")
    first_path, first = indexes[0]
    objects: dict[str, dict] = {}
    failed: dict[str, str] = {}
    for path, index in indexes:
        if index["render_config"] != first["render_config"]:
            raise ValueError(f"{path}: rendered with other settings than {first_path}; "
                             "merge caches of one render configuration only")
        for oid, entry in index["objects"].items():
            if oid in objects and objects[oid]["mesh_sha256"] != entry["mesh_sha256"]:
                raise ValueError(f"{path}: object {oid!r} has another mesh than in an "
                                 "earlier cache; give its file another name")
            objects[oid] = entry
        failed.update(index["failed"])
    failed = {oid: why for oid, why in failed.items() if oid not in objects}
    return {"format_version": FORMAT_VERSION, "cad_dir": first["cad_dir"],
            "render_config": first["render_config"], "objects": dict(sorted(objects.items())),
            "failed": dict(sorted(failed.items()))}


def rebuild_render_index(cache_dir: Path) -> dict:
    """index.json rebuilt from the share indexes in cache_dir/index.d (one merge at a time:
    the last share to finish sees every other share's final index). Returns it."""
    cache_dir = Path(cache_dir)
    with file_lock(cache_dir / ".index.lock", "rgb2cad render (index)", wait=True):
        shares = sorted((cache_dir / SHARE_INDEX_DIR).glob("*.json"))
        index = union_indexes([(p, read_index_file(p)) for p in shares])
        write_index_file(cache_dir / INDEX_NAME, index)
    return index


def read_render_index(cache_dir: Path) -> list[CacheEntry]:
    """Entries of a render cache, sorted by object id. Raises FileNotFoundError naming the fix."""
    cache_dir = Path(cache_dir)
    path = cache_dir / INDEX_NAME
    if not path.is_file():
        raise FileNotFoundError(f"{path}: not a render cache (no {INDEX_NAME}); "
                                "run `rgb2cad render --out DIR` first")
    try:
        index = json.loads(path.read_text())
        objects = index["objects"]
    except (ValueError, KeyError) as exc:
        raise ValueError(f"{path}: damaged index ({exc}); run `rgb2cad render` again") from None
    return [CacheEntry(oid, cache_dir / e["shard"], e["mesh_path"], int(e["num_views"]),
                       cache_dir / e["rgbd_shard"] if e.get("rgbd_shard") else None)
            for oid, e in sorted(objects.items())]


PAIRS_FOLDER = "pix3d_pairs"  # under the cache: pairs shards and their index
PAIRS_INDEX_NAME = "index.json"


def write_pairs_index(pairs_dir: Path, root: Path, shards: list[Path]) -> None:
    """Record in pairs_dir/index.json which shards (in pairs_dir) hold the pairs of the Pix3D
    folder `root`, keeping the entries of other folders."""
    path = Path(pairs_dir) / PAIRS_INDEX_NAME
    index = json.loads(path.read_text()) if path.is_file() else {}
    index[str(Path(root).resolve())] = sorted(Path(s).name for s in shards)
    write_text_atomic(path, json.dumps(index, indent=1, sort_keys=True) + "\n")


def read_pairs_index(pairs_dir: Path, root: Path) -> list[Path] | None:
    """The pairs shards of the Pix3D folder `root` in pairs_dir (absolute), or None where
    they were never rendered there."""
    path = Path(pairs_dir) / PAIRS_INDEX_NAME
    if not path.is_file():
        return None
    try:
        names = json.loads(path.read_text()).get(str(Path(root).resolve()))
    except ValueError as exc:
        raise ValueError(f"{path}: damaged index ({exc}); render the pairs again") from None
    return None if names is None else [Path(pairs_dir) / n for n in names]
