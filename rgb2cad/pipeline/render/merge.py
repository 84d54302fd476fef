"""`rgb2cad merge` of render caches: the caches that N share jobs wrote into N folders, or
the share indexes that they wrote into one, become one cache as one job would have written
it (the same shard files, byte for byte, and the same index.json)."""

from __future__ import annotations

import logging
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from rgb2cad.cache.atomic import atomic_path
from rgb2cad.cache.lock import exclusive_lock
from rgb2cad.cache.render_index import (
    INDEX_NAME,
    SHARE_INDEX_DIR,
    read_index_file,
    union_indexes,
    write_index_file,
)
from rgb2cad.cache.shards import DEPTH, RGBD, check_shard

log = logging.getLogger(__name__)
SETTINGS_NAME = "render_config.json"


@dataclass
class CacheMergeSummary:
    objects: int = 0  # in the merged index
    copied: int = 0  # shard files copied into the output
    failed: dict[str, str] = field(default_factory=dict)  # object id -> reason (as rendered)
    missing_shares: list[str] = field(default_factory=list)  # "3/4": no index of that share


def missing_shares(share_indexes: list[Path]) -> list[str]:
    """Shares "I/N" without an index among files named I-of-N.json: their jobs never
    finished a first object, or never ran."""
    seen: dict[int, set[int]] = {}
    for path in share_indexes:
        index, _, count = path.stem.partition("-of-")
        if index.isdigit() and count.isdigit():
            seen.setdefault(int(count), set()).add(int(index))
    return [f"{i}/{n}" for n, have in sorted(seen.items()) for i in range(1, n + 1)
            if i not in have]


def cache_indexes(cache_dir: Path) -> list[tuple[Path, dict]]:
    """The (path, index) pairs of a render cache: its share indexes where it has them
    (a folder that share jobs wrote into), else its index.json."""
    cache_dir = Path(cache_dir)
    shares = sorted((cache_dir / SHARE_INDEX_DIR).glob("*.json"))
    paths = shares or [cache_dir / INDEX_NAME]
    if not paths[0].is_file():
        raise FileNotFoundError(f"{cache_dir}: not a render cache (no {INDEX_NAME} and no "
                                f"{SHARE_INDEX_DIR}/); give the folders that render wrote")
    return [(p, read_index_file(p)) for p in paths]


def _copy_atomic(source: Path, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(target) as tmp:
        shutil.copyfile(source, tmp)


def merge_caches(out_dir: Path, sources: list[Path]) -> CacheMergeSummary:
    """Merge the render caches `sources` into out_dir (which may be one of them, or a folder
    that shares were rendered into, given alone). Shards out_dir lacks, or holds damaged, are
    copied (to a temporary name, then renamed); index.json is written last, so an
    interrupted merge is simply run again. ValueError where the caches' settings differ."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = CacheMergeSummary()
    with exclusive_lock(out_dir, "rgb2cad merge"):
        folders = [Path(s) for s in sources] or [out_dir]
        if out_dir.resolve() not in {f.resolve() for f in folders} and \
                (out_dir / INDEX_NAME).is_file():
            folders.insert(0, out_dir)
        indexes = [(folder, p, index) for folder in folders
                   for p, index in cache_indexes(folder)]
        summary.missing_shares = missing_shares([p for _, p, _ in indexes
                                                 if p.parent.name == SHARE_INDEX_DIR])
        for share in summary.missing_shares:
            log.warning("share %s has no index: its job did not run or finish; run `rgb2cad "
                        "render --shard %s` into that folder, then merge again", share, share)
        merged = union_indexes([(p, index) for _, p, index in indexes])
        for folder, _, index in indexes:
            for oid, entry in index["objects"].items():
                for key, kind in (("shard", DEPTH), ("rgbd_shard", RGBD)):
                    if key not in entry or folder.resolve() == out_dir.resolve():
                        continue
                    rel = entry[key]
                    expected = Path(rel).stem
                    if check_shard(out_dir / rel, kind, expected) is None:
                        continue
                    problem = check_shard(folder / rel, kind, expected)
                    if problem is not None:
                        raise ValueError(f"{folder / rel}: the shard of {oid!r} is {problem}; "
                                         "render that share again, then merge")
                    _copy_atomic(folder / rel, out_dir / rel)
                    summary.copied += 1
            if not (out_dir / SETTINGS_NAME).is_file() and (folder / SETTINGS_NAME).is_file():
                _copy_atomic(folder / SETTINGS_NAME, out_dir / SETTINGS_NAME)
        cad_dirs = {index["cad_dir"] for _, _, index in indexes}
        if len(cad_dirs) > 1:
            log.warning("the caches were rendered from %d CAD folders; index.json names %s",
                        len(cad_dirs), merged["cad_dir"])
        write_index_file(out_dir / INDEX_NAME, merged)
    summary.objects = len(merged["objects"])
    summary.failed = dict(merged["failed"])
    return summary
