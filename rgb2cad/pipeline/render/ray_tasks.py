"""Rendering on Ray (`rgb2cad render --ray auto|ADDRESS`, the optional extra rgb2cad[ray]):
one Ray task per shard, each one Blender process with its CPUs declared, retried by Ray
where its worker dies; views stream back to the driver's progress bar through a small
actor. The tasks write their shards straight into the cache folder, so on a cluster it must
be on a filesystem every node shares (docs/scaling.md)."""

from __future__ import annotations

from collections.abc import Callable, Iterator

from rgb2cad.pipeline.ray_runtime import POLL_S, Progress, connect, import_ray, task_error
from rgb2cad.pipeline.render.jobs import ShardTask, run_shard_task


def ray_completions(specs: list[ShardTask], address: str, workers: int, cpus_per_task: int,
                    retries: int, on_views: Callable[[int], None]
                    ) -> Iterator[tuple[ShardTask, int, Exception | None]]:
    """(task, views, error) as each shard finishes on Ray; `on_views(n)` as views arrive."""
    ray = import_ray()
    started = connect(ray, address, workers, cpus_per_task)
    try:
        progress = ray.remote(num_cpus=0)(Progress).remote()
        remote = ray.remote(_render_on_ray).options(num_cpus=cpus_per_task,
                                                    max_retries=retries)
        pending = {remote.remote(spec, progress): spec for spec in specs}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1, timeout=POLL_S)
            on_views(ray.get(progress.take.remote()))
            for ref in done:
                spec = pending.pop(ref)
                try:
                    yield spec, ray.get(ref), None
                except Exception as exc:  # reported per object by the caller
                    yield spec, 0, task_error(exc, retries)
        on_views(ray.get(progress.take.remote()))
    finally:
        if started:
            ray.shutdown()


def _render_on_ray(spec: ShardTask, progress) -> int:
    """The Ray task: one shard, its views counted on the progress actor as they come."""
    return run_shard_task(spec, lambda: progress.add.remote(1))
