"""The render stage: a folder of CAD files to a content-addressed cache of depth shards.

Layout of the cache folder (docs/formats.md):
    index.json            objects of the last run and their shards, failures with reasons
    render_config.json    the RenderConfig of the last run
    shards/<key>.h5       one shard per (mesh content, render config)
    exr/<object_id>/      EXRs, only with keep_exr
    work/                 scratch folders of running jobs
"""

from __future__ import annotations

import logging
import os
import shutil
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from rgb2cad.cache.atomic import remove_stale_temporaries, write_text_atomic
from rgb2cad.cache.render_index import write_render_index
from rgb2cad.cache.render_shard import cache_key, check_render_shard
from rgb2cad.pipeline.meshes import CadFile, MeshError, file_sha256, find_cad_files, load_mesh
from rgb2cad.pipeline.render_config import RenderConfig
from rgb2cad.pipeline.render_jobs import ObjectJob, RenderError, render_object

log = logging.getLogger(__name__)

@dataclass(frozen=True)
class RenderOptions:
    """How the stage runs; none of it changes the pixels, so none of it is in the cache key."""

    workers: int = 2  # Blender processes in parallel (each with cores // workers threads)
    timeout_s: float | None = None  # per object; None scales with the number of views
    keep_exr: bool = False
    force: bool = False  # re-render shards that are already complete
    exr_codec: str = "NONE"  # the EXRs are read once and deleted: compressing them costs time
    progress: bool = True

    def object_timeout(self, num_views: int) -> float:
        return self.timeout_s if self.timeout_s is not None else 120.0 + 0.5 * num_views


@dataclass
class RenderSummary:
    rendered: list[str] = field(default_factory=list)
    cached: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)  # object id -> reason
    views_rendered: int = 0
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.failed


def index_entry(cad: CadFile, mesh_sha256: str, key: str, num_views: int) -> dict:
    return {"shard": f"shards/{key}.h5", "mesh_path": cad.rel_path, "mesh_sha256": mesh_sha256,
            "num_views": num_views}


def render_cache(
    cad_dir: Path,
    out_dir: Path,
    config: RenderConfig | None = None,
    options: RenderOptions | None = None,
    worker_argv: list[str] | None = None,
) -> RenderSummary:
    """Render every CAD file under `cad_dir` into the cache at `out_dir`; returns a summary.

    One bad mesh or one Blender crash fails that object only. Complete shards whose key
    matches are skipped unless options.force; damaged ones are rendered again.
    """
    config = config or RenderConfig()
    options = options or RenderOptions()
    start = time.perf_counter()
    cad_dir, out_dir = Path(cad_dir).resolve(), Path(out_dir)
    (out_dir / "shards").mkdir(parents=True, exist_ok=True)
    stale = remove_stale_temporaries(out_dir / "shards") + remove_stale_temporaries(out_dir)
    if stale:
        log.info("removed %d half-written file(s) of an interrupted run", stale)
    shutil.rmtree(out_dir / "work", ignore_errors=True)
    write_text_atomic(out_dir / "render_config.json", config.to_json() + "\n")

    summary = RenderSummary()
    entries: dict[str, dict] = {}
    # key -> the objects with those mesh bytes: rendered once, shared by all of them.
    todo: dict[str, list[tuple[CadFile, str]]] = {}
    config_json = config.to_json()
    num_views = config.num_views()
    cad_files = find_cad_files(cad_dir)
    if not cad_files:
        raise MeshError(f"{cad_dir}: no CAD files (obj, ply, stl, off, glb, gltf) found")
    for cad in cad_files:
        try:
            sha = file_sha256(cad.path)
        except OSError as exc:
            summary.failed[cad.object_id] = f"{cad.path}: cannot read ({exc.strerror})"
            log.error("%s", summary.failed[cad.object_id])
            continue
        key = cache_key(sha, config_json)
        if key in todo:
            todo[key].append((cad, sha))
            continue
        shard = out_dir / "shards" / f"{key}.h5"
        problem = "forced" if options.force else check_render_shard(shard, key)
        if problem is None:
            summary.cached.append(cad.object_id)
            entries[cad.object_id] = index_entry(cad, sha, key, num_views)
            continue
        if problem not in ("missing", "forced"):
            log.warning("%s: shard %s is %s; rendering it again", cad.object_id, shard, problem)
        todo[key] = [(cad, sha)]

    threads = max(1, (os.cpu_count() or 1) // options.workers)
    bar = tqdm(total=num_views * len(todo), unit="view", disable=not options.progress or not todo,
               dynamic_ncols=True, desc=f"objects 0/{len(todo)}")

    def task(key: str) -> int:
        cad, sha = todo[key][0]
        mesh = load_mesh(cad.path)
        job = ObjectJob(cad.object_id, cad.rel_path, sha, out_dir / "shards" / f"{key}.h5",
                        out_dir / "work" / f"{key}-{os.getpid()}",
                        out_dir / "exr" / cad.object_id if options.keep_exr else None)
        return render_object(job, mesh, config, threads=threads,
                             timeout_s=options.object_timeout(num_views),
                             on_view=lambda: bar.update(1), worker_argv=worker_argv,
                             exr_codec=options.exr_codec)

    with ThreadPoolExecutor(max_workers=options.workers) as pool:
        futures = {pool.submit(task, key): key for key in todo}
        for done, future in enumerate(as_completed(futures), start=1):
            key = futures[future]
            bar.set_description(f"objects {done}/{len(todo)}")
            first, _ = todo[key][0]
            try:
                summary.views_rendered += future.result()
            except Exception as exc:  # a bad mesh, a Blender crash or anything else: one object
                if isinstance(exc, MeshError):
                    reason = str(exc)
                elif isinstance(exc, RenderError):
                    reason = f"{first.path}: {exc}"
                else:
                    reason = f"{first.path}: unexpected {type(exc).__name__}: {exc}"
                log.error("%s", reason)
                for cad, _ in todo[key]:
                    summary.failed[cad.object_id] = reason
                continue
            for i, (cad, sha) in enumerate(todo[key]):
                (summary.cached if i else summary.rendered).append(cad.object_id)
                entries[cad.object_id] = index_entry(cad, sha, key, num_views)
            write_render_index(out_dir, config_json, cad_dir, entries, summary.failed)
    bar.close()
    shutil.rmtree(out_dir / "work", ignore_errors=True)
    write_render_index(out_dir, config_json, cad_dir, entries, summary.failed)
    summary.seconds = time.perf_counter() - start
    return summary
