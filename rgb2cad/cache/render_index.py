"""The render cache's index.json: which shard holds which object (docs/formats.md)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from rgb2cad.cache.atomic import write_text_atomic
from rgb2cad.cache.shards import FORMAT_VERSION

INDEX_NAME = "index.json"


@dataclass(frozen=True)
class CacheEntry:
    object_id: str
    shard_path: Path  # absolute; the depth grid
    mesh_path: str  # relative to the CAD folder the cache was rendered from
    num_views: int
    rgbd_path: Path | None = None  # absolute; colour views, when rendered


def write_render_index(cache_dir: Path, render_config_json: str, cad_dir: Path,
                       objects: dict[str, dict], failed: dict[str, str]) -> None:
    """Write index.json atomically. `objects` maps object id to its entry (shard, mesh_path,
    mesh_sha256, num_views); `failed` maps object id to the reason it has no shard."""
    index = {
        "format_version": FORMAT_VERSION,
        "cad_dir": str(cad_dir),
        "render_config": json.loads(render_config_json),
        "objects": dict(sorted(objects.items())),
        "failed": dict(sorted(failed.items())),
    }
    write_text_atomic(Path(cache_dir) / INDEX_NAME, json.dumps(index, indent=1) + "\n")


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
