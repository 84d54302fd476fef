"""The render stage: a folder of CAD files to a content-addressed cache of view shards.

Layout of the cache folder (docs/formats.md):
    index.json            objects of the last run and their shards, failures with reasons
    index.d/<I>-of-<N>.json   the same, of one share (`--shard I/N`); index.json is their union
    render_config.json    the settings of the last run (RenderConfig and RGBDConfig)
    shards/<key>.h5       depth grid, one per (mesh content, render config)
    rgbd/<key>.h5         colour views with object depth, one per (mesh content, rgbd config)
    exr/<object_id>/<kind>/  EXRs (kind: depth, rgbd), only with keep_exr
    work/                 scratch folders of running jobs
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from rgb2cad.cache.atomic import WriteError, remove_stale_temporaries, write_text_atomic
from rgb2cad.cache.lock import exclusive_lock, file_lock
from rgb2cad.cache.render_index import (
    INDEX_NAME,
    SHARE_INDEX_DIR,
    rebuild_render_index,
    write_render_index,
)
from rgb2cad.cache.shards import DEPTH, RGBD, ShardKind, cache_key, check_shard
from rgb2cad.pipeline.meshes import (
    CadFile,
    MeshError,
    file_sha256,
    find_cad_files,
)
from rgb2cad.pipeline.render.appearance import RGBDConfig
from rgb2cad.pipeline.render.config import RenderConfig
from rgb2cad.pipeline.render.jobs import (
    ObjectJob,
    RenderError,
    ShardTask,
    run_shard_task,
)
from rgb2cad.pipeline.sharding import Share, file_cost, select_share

log = logging.getLogger(__name__)
SHARD_FOLDERS = {DEPTH.name: "shards", RGBD.name: "rgbd"}


@dataclass(frozen=True)
class RenderOptions:
    """How the stage runs; none of it changes the pixels, so none of it is in the cache key."""

    workers: int = 2  # Blender processes in parallel (each with cores // workers threads)
    timeout_s: float | None = None  # per object; None scales with the number of views
    keep_exr: bool = False
    force: bool = False  # re-render shards that are already complete
    exr_codec: str = "NONE"  # the EXRs are read once and deleted: compressing them costs time
    progress: bool = True
    # Another render into the same cache: wait for it to finish (then skip what it made), or
    # stop with CacheLockedError naming it.
    wait: bool = True
    # Only this share of the catalogue (N jobs into one shared folder or N folders); the
    # other shares' jobs may write to the same cache meanwhile.
    shard: Share | None = None
    # Ray instead of local threads: "auto" starts a local Ray runtime of `workers` tasks at
    # a time, else the address of a running cluster; one task per shard, each one Blender
    # process with ray_cpus CPUs (and threads), retried ray_retries times if its worker dies.
    ray: str | None = None
    ray_cpus: int = 1
    ray_retries: int = 2

    def object_timeout(self, num_views: int, seconds_per_view: float = 0.5) -> float:
        if self.timeout_s is not None:
            return self.timeout_s
        return 120.0 + seconds_per_view * num_views


@dataclass
class RenderSummary:
    rendered: list[str] = field(default_factory=list)  # object ids that got a new shard
    cached: list[str] = field(default_factory=list)  # object ids whose shards were complete
    failed: dict[str, str] = field(default_factory=dict)  # object id -> reason
    views_rendered: int = 0
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.failed


@dataclass
class _Task:
    kind: ShardKind
    key: str
    objects: list[tuple[CadFile, str]]  # the files with these bytes: rendered once, shared
    num_views: int


def render_cache(
    cad_dir: Path,
    out_dir: Path,
    config: RenderConfig | None = None,
    options: RenderOptions | None = None,
    worker_argv: list[str] | None = None,
    rgbd: RGBDConfig | None = None,
) -> RenderSummary:
    """Render every CAD file under `cad_dir` into the cache at `out_dir`; returns a summary.

    Renders the depth grid of `config` and, when `rgbd.views > 0`, that many randomised colour
    views with aligned object depth. One bad mesh or one Blender crash fails that object only.
    Complete shards whose key matches are skipped unless options.force; damaged ones are
    rendered again. While another process renders into out_dir, waits for it (or, with
    options.wait False, raises CacheLockedError).
    """
    def waiting(holder: str) -> None:
        log.warning("%s: %s is writing to this cache; waiting for it to finish", out_dir,
                    holder)

    options = options or RenderOptions()
    if options.shard is None:
        lock = exclusive_lock(Path(out_dir), "rgb2cad render", options.wait, waiting)
    else:  # the shares of one catalogue run side by side; one job per share
        lock = file_lock(Path(out_dir) / f".lock-{options.shard.tag}",
                         f"rgb2cad render --shard {options.shard.index}/{options.shard.count}",
                         options.wait, waiting)
    with lock:
        return _render_locked(cad_dir, out_dir, config, options, worker_argv, rgbd)


def _prepare(out_dir: Path, config: RenderConfig, rgbd: RGBDConfig, work: Path,
             sharded: bool) -> None:
    """Folders made, what an interrupted run left half-written removed, settings written.
    A share leaves the other shares' files alone (they may be writing them now); it removes
    its own leftovers once it knows its shards (_remove_own_leftovers)."""
    for folder in SHARD_FOLDERS.values():
        (out_dir / folder).mkdir(parents=True, exist_ok=True)
    if not sharded:
        stale = sum(remove_stale_temporaries(out_dir / f) for f in SHARD_FOLDERS.values())
        if stale + remove_stale_temporaries(out_dir):
            log.info("removed half-written file(s) of an interrupted run")
    shutil.rmtree(work, ignore_errors=True)
    settings = {"render_config": json.loads(config.to_json()),
                "rgbd_config": json.loads(rgbd.to_json())}
    write_text_atomic(out_dir / "render_config.json", json.dumps(settings, indent=1) + "\n")


def _plan(cad_files: list[CadFile], out_dir: Path, config: RenderConfig, rgbd: RGBDConfig,
          options: RenderOptions, summary: RenderSummary):
    """The index entry of every readable CAD file, and the shards still to render (one task
    per distinct mesh content and kind). Objects with nothing to render go to summary.cached,
    unreadable files to summary.failed."""
    kinds = [(DEPTH, config.to_json(), config.num_views())]
    if rgbd.views > 0:
        kinds.append((RGBD, rgbd.to_json(), rgbd.views))
    entries: dict[str, dict] = {}
    tasks: dict[str, _Task] = {}
    for cad in cad_files:
        try:
            sha = file_sha256(cad.path)
        except OSError as exc:
            summary.failed[cad.object_id] = f"{cad.path}: cannot read ({exc.strerror})"
            log.error("%s", summary.failed[cad.object_id])
            continue
        entries[cad.object_id] = {"mesh_path": cad.rel_path, "mesh_sha256": sha,
                                  "num_views": config.num_views()}
        fresh = False
        for kind, config_json, num_views in kinds:
            key = cache_key(sha, config_json, kind)
            rel = f"{SHARD_FOLDERS[kind.name]}/{key}.h5"
            entries[cad.object_id][f"{'rgbd_' if kind is RGBD else ''}shard"] = rel
            if key in tasks:
                tasks[key].objects.append((cad, sha))
                fresh = True
                continue
            problem = "forced" if options.force else check_shard(out_dir / rel, kind, key)
            if problem is None:
                continue
            if problem not in ("missing", "forced"):
                log.warning("%s: %s is %s; rendering it again", cad.object_id, rel, problem)
            tasks[key] = _Task(kind, key, [(cad, sha)], num_views)
            fresh = True
        if rgbd.views > 0:
            entries[cad.object_id]["rgbd_views"] = rgbd.views
        if not fresh:
            summary.cached.append(cad.object_id)
    return entries, tasks


def _shard_task(task: _Task, out_dir: Path, work: Path, config: RenderConfig, rgbd: RGBDConfig,
                options: RenderOptions, threads: int, worker_argv) -> ShardTask:
    """The complete, picklable job of one shard (see ShardTask)."""
    cad, sha = task.objects[0]
    folder = SHARD_FOLDERS[task.kind.name]
    keep = out_dir / "exr" / cad.object_id / task.kind.name if options.keep_exr else None
    job = ObjectJob(cad.object_id, cad.rel_path, sha, out_dir / folder / f"{task.key}.h5",
                    work / f"{task.key}-{os.getpid()}", keep)
    per_view = 0.5 if task.kind is DEPTH else 10.0 * rgbd.samples / 16
    return ShardTask(job, Path(cad.path).resolve(), task.kind.name, config, rgbd,
                     options.ray_cpus if options.ray else threads,
                     options.object_timeout(task.num_views, per_view),
                     tuple(worker_argv) if worker_argv else None, options.exr_codec)


def _local_completions(specs: list[ShardTask], workers: int, on_view):
    """(task, views, error) as each shard finishes, `workers` Blender processes at a time."""
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(run_shard_task, spec, on_view): spec for spec in specs}
        for future in as_completed(futures):
            try:
                yield futures[future], future.result(), None
            except Exception as exc:  # reported per object by the caller
                yield futures[future], 0, exc


def _failure_reason(exc: Exception, path: Path) -> str:
    if isinstance(exc, (MeshError, WriteError)):  # their messages name the file and the fix
        return str(exc)
    if isinstance(exc, RenderError):
        return f"{path}: {exc}"
    return f"{path}: unexpected {type(exc).__name__}: {exc}"


def _share_of(cad_files: list[CadFile], share: Share | None) -> list[CadFile]:
    """The CAD files of `share`, balanced by file size (the same split in every job)."""
    if share is None:
        return cad_files
    mine = select_share({cad.object_id: file_cost(cad.path) for cad in cad_files}, share)
    return [cad for cad in cad_files if cad.object_id in mine]


def _remove_own_leftovers(out_dir: Path, tasks: dict[str, _Task]) -> None:
    """Half-written shards of a killed run of this share (the shards it renders now)."""
    for task in tasks.values():
        for tmp in (out_dir / SHARD_FOLDERS[task.kind.name]).glob(f"{task.key}.h5.tmp-*"):
            tmp.unlink(missing_ok=True)


def _render_locked(cad_dir, out_dir, config, options, worker_argv, rgbd) -> RenderSummary:
    config = config or RenderConfig()
    rgbd = rgbd or RGBDConfig()
    start = time.perf_counter()
    cad_dir, out_dir = Path(cad_dir).resolve(), Path(out_dir)
    share = options.shard
    work = out_dir / "work" / share.tag if share else out_dir / "work"
    index_name = f"{SHARE_INDEX_DIR}/{share.tag}.json" if share else INDEX_NAME
    _prepare(out_dir, config, rgbd, work, share is not None)
    all_files = find_cad_files(cad_dir)
    if not all_files:
        raise MeshError(f"{cad_dir}: no CAD files (obj, ply, stl, off, glb, gltf) found")
    cad_files = _share_of(all_files, share)
    if share:
        log.info("share %d/%d: %d of %d objects", share.index, share.count, len(cad_files),
                 len(all_files))
    summary = RenderSummary()
    config_json = config.to_json()
    entries, tasks = _plan(cad_files, out_dir, config, rgbd, options, summary)
    if share:
        _remove_own_leftovers(out_dir, tasks)
    pending = {oid for task in tasks.values() for oid in (c.object_id for c, _ in task.objects)}
    ready = {oid: e for oid, e in entries.items() if oid not in pending}

    def write_index() -> None:
        write_render_index(out_dir, config_json, cad_dir, ready, summary.failed, index_name)

    write_index()

    threads = max(1, (os.cpu_count() or 1) // options.workers)
    total_views = sum(t.num_views for t in tasks.values())
    objects_todo = len(pending)
    bar = tqdm(total=total_views, unit="view", disable=not options.progress or not tasks,
               dynamic_ncols=True, desc=f"objects 0/{objects_todo}")

    specs = {_shard_task(task, out_dir, work, config, rgbd, options, threads, worker_argv): task
             for task in tasks.values()}
    if options.ray:
        from rgb2cad.pipeline.render.ray_tasks import ray_completions

        completions = ray_completions(list(specs), options.ray, options.workers,
                                      options.ray_cpus, options.ray_retries, bar.update)
    else:
        completions = _local_completions(list(specs), options.workers, lambda: bar.update(1))
    remaining = Counter(c.object_id for task in tasks.values() for c, _ in task.objects)
    objects_done = 0
    for spec, views, error in completions:
        task = specs[spec]
        summary.views_rendered += views
        reason = None
        if error is not None:  # a bad mesh, a Blender crash or anything else: one object
            reason = _failure_reason(error, task.objects[0][0].path)
            log.error("%s", reason)
        for i, (cad, _) in enumerate(task.objects):
            oid = cad.object_id
            if reason is not None:
                summary.failed[oid] = reason
            remaining[oid] -= 1
            if remaining[oid] == 0:
                objects_done += 1
                if oid not in summary.failed:
                    (summary.cached if i else summary.rendered).append(oid)
                    ready[oid] = entries[oid]
        bar.set_description(f"objects {objects_done}/{objects_todo}")
        write_index()
    bar.close()
    shutil.rmtree(work, ignore_errors=True)
    write_index()
    if share:
        rebuild_render_index(out_dir)
    else:  # the whole catalogue's index supersedes any shares'
        shutil.rmtree(out_dir / SHARE_INDEX_DIR, ignore_errors=True)
    summary.seconds = time.perf_counter() - start
    return summary
