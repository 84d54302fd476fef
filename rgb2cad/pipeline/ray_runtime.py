"""Ray, for the stages that run on it (`render --ray`, `export --ray`; the optional extra
rgb2cad[ray]): starting or joining a runtime, a progress actor, the task's own error out of
Ray's wrapper. Ray schedules; nothing here does."""

from __future__ import annotations

import logging

POLL_S = 0.5  # how often the progress bar hears from the tasks


class RayUnavailableError(RuntimeError):
    """Ray is not installed, or its cluster cannot be reached; the message says which."""


def import_ray():
    try:
        import ray
    except ImportError:
        raise RayUnavailableError("--ray needs the ray package: pip install 'rgb2cad[ray]'") \
            from None
    return ray


def connect(ray, address: str, workers: int, cpus_per_task: int) -> bool:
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


class Progress:
    """Units of work done since the driver last asked (run as a Ray actor)."""

    def __init__(self) -> None:
        self.done = 0

    def add(self, n: int) -> None:
        self.done += n

    def take(self) -> int:
        done, self.done = self.done, 0
        return done


def task_error(exc: Exception, retries: int) -> Exception:
    """The task's own exception (a RenderError, a MeshError) out of Ray's wrapper; a worker
    that kept dying as a RuntimeError saying so."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, Exception):
        return cause
    name = type(exc).__name__
    if "WorkerCrashed" in name or "NodeDied" in name or "ActorDied" in name:
        return RuntimeError(f"its Ray worker died {retries + 1} times ({name})")
    return exc
