"""Rendering on Ray (`rgb2cad render --ray auto|ADDRESS`, the optional extra rgb2cad[ray]):
one Ray task per shard, each one Blender process with its CPUs declared, retried by Ray
where its worker dies; views stream back to the driver's progress bar through a small
actor. Ray schedules; nothing here does. The tasks write their shards straight into the
cache folder, so on a cluster it must be on a filesystem every node shares
(docs/scaling.md)."""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator

from rgb2cad.pipeline.render.jobs import ShardTask, run_shard_task

log = logging.getLogger(__name__)
POLL_S = 0.5  # how often the progress bar hears from the tasks


class RayUnavailableError(RuntimeError):
    """Ray is not installed, or its cluster cannot be reached; the message says which."""


def _ray():
    try:
        import ray
    except ImportError:
        raise RayUnavailableError("--ray needs the ray package: pip install 'rgb2cad[ray]'") \
            from None
    return ray


def _connect(ray, address: str, workers: int, cpus_per_task: int) -> bool:
    """Start (auto: a local runtime of `workers` tasks at a time) or join (an address) Ray;
    True where this call started it, so it is shut down afterwards."""
    if ray.is_initialized():
        return False
    try:
        if address == "auto":
            ray.init(address="local", num_cpus=workers * cpus_per_task,
                     include_dashboard=False, log_to_driver=False,
                     logging_level=logging.WARNING)
        else:
            ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise RayUnavailableError(f"--ray {address}: cannot start or reach Ray ({exc}); give "
                                  "`auto` or the address `ray start --head` printed") from None
    return True


def ray_completions(specs: list[ShardTask], address: str, workers: int, cpus_per_task: int,
                    retries: int, on_views: Callable[[int], None]
                    ) -> Iterator[tuple[ShardTask, int, Exception | None]]:
    """(task, views, error) as each shard finishes on Ray; `on_views(n)` as views arrive."""
    ray = _ray()
    started = _connect(ray, address, workers, cpus_per_task)
    try:
        progress = ray.remote(num_cpus=0)(_Progress).remote()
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
                except Exception as exc:  # noqa: BLE001 - reported per object by the caller
                    yield spec, 0, _cause(exc, retries)
        on_views(ray.get(progress.take.remote()))
    finally:
        if started:
            ray.shutdown()


def _render_on_ray(spec: ShardTask, progress) -> int:
    """The Ray task: one shard, its views counted on the progress actor as they come."""
    return run_shard_task(spec, lambda: progress.add.remote(1))


class _Progress:
    """Views rendered since the driver last asked (a Ray actor)."""

    def __init__(self) -> None:
        self.views = 0

    def add(self, n: int) -> None:
        self.views += n

    def take(self) -> int:
        views, self.views = self.views, 0
        return views


def _cause(exc: Exception, retries: int) -> Exception:
    """The task's own exception (a RenderError, a MeshError) out of Ray's wrapper; a worker
    that kept dying as a RuntimeError saying so."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, Exception):
        return cause
    name = type(exc).__name__
    if "WorkerCrashed" in name or "NodeDied" in name or "ActorDied" in name:
        return RuntimeError(f"its Ray worker died {retries + 1} times ({name})")
    return exc
