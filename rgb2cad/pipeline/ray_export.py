"""Export on Ray (`rgb2cad export --ray auto|ADDRESS --workers N`): N Ray tasks, each the
export of one share of the catalogue (`--shard I/N`) into the same repository, each object
a part of its own that the shares fold in under the repository's lock. One task per share,
not per object: each task loads the model once. Objects stream back to the driver's progress
bar through an actor; a task whose worker dies is retried by Ray and skips the objects its
first run finished. The repository must be on a filesystem every node shares."""

from __future__ import annotations

from pathlib import Path

from rgb2cad.pipeline.export import (
    ExportConfig,
    ExportSummary,
    export_repository,
    index_catalogue,
)
from rgb2cad.pipeline.ray_runtime import POLL_S, Progress, connect, import_ray, task_error
from rgb2cad.pipeline.sharding import Share


def export_on_ray(cache_dir: Path, run_dir: Path, out_path: Path, address: str, tasks: int,
                  object_ids: list[str] | None = None, config: ExportConfig = ExportConfig(),
                  force: bool = False, device: str = "cpu", cpus_per_task: int = 1,
                  retries: int = 2, progress: bool = True) -> ExportSummary:
    """export_repository's result, its shares run as `tasks` Ray tasks of cpus_per_task CPUs
    (torch's threads). A share that fails as a whole (its task died every time) fails its
    objects with the reason."""
    from tqdm import tqdm

    from rgb2cad.cache.render_index import read_render_index

    ray = import_ray()
    started = connect(ray, address, tasks, cpus_per_task)
    total = len(object_ids or read_render_index(cache_dir))
    bar = tqdm(total=total, unit="object", disable=not progress, dynamic_ncols=True)
    summary = ExportSummary()
    try:
        counter = ray.remote(num_cpus=0)(Progress).remote()
        remote = ray.remote(_export_share).options(num_cpus=cpus_per_task, max_retries=retries)
        pending = {remote.remote(Path(cache_dir), Path(run_dir), Path(out_path), object_ids,
                                 config, force, device, Share(i, tasks), cpus_per_task,
                                 counter): i for i in range(1, tasks + 1)}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1, timeout=POLL_S)
            bar.update(ray.get(counter.take.remote()))
            for ref in done:
                share = pending.pop(ref)
                try:
                    part = ray.get(ref)
                except Exception as exc:  # the whole share: its task kept dying
                    reason = f"share {share}/{tasks}: {task_error(exc, retries)}"
                    summary.failed[f"share {share}/{tasks}"] = reason
                    continue
                summary.exported += part.exported
                summary.skipped += part.skipped
                summary.failed.update(part.failed)
        bar.update(ray.get(counter.take.remote()))
    finally:
        bar.close()
        if started:
            ray.shutdown()
    index_catalogue(out_path)  # the shares leave it to the whole
    summary.exported.sort()
    summary.skipped.sort()
    return summary


def _export_share(cache_dir, run_dir, out_path, object_ids, config, force, device, share,
                  threads, counter) -> ExportSummary:
    """The Ray task: one share's export, its objects counted on the actor as they end."""
    import torch

    torch.set_num_threads(threads)
    return export_repository(cache_dir, run_dir, out_path, object_ids, config, force,
                             progress=False, device=device, shard=share,
                             on_object=lambda _: counter.add.remote(1))
