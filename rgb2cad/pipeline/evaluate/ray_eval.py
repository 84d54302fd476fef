"""Evaluation on Ray (`rgb2cad evaluate --ray auto|ADDRESS --workers N`): N Ray actors, each
holding one Estimator (a model and the repositories are too large to send with every
image), share the data set's images; a dead actor is restarted and its image retried by Ray.
The photos must be readable at the same paths on every node."""

from __future__ import annotations

from collections.abc import Callable, Iterator

from rgb2cad.pipeline.ray_runtime import connect, import_ray

RETRIES = 2


class _Evaluator:
    """One Ray actor: start(*init) makes its Estimator once; work(...) evaluates every
    method on the instances of one image (the functions of a process pool's worker)."""

    def __init__(self, start: Callable, work: Callable, *init) -> None:
        self.work = work
        start(*init, own_process=False)

    def group(self, index: int, group, methods, modality, seed: int):
        return self.work(index, group, methods, modality, seed)


def ray_groups(groups: list, start: Callable, work: Callable, init: tuple, methods,
               modality: str, seed: int, address: str, workers: int, cpus_per_actor: int
               ) -> Iterator[tuple[int, list]]:
    """(image index, results) as each image's instances are evaluated on Ray; `init` is
    (model path, device, repos, config, threads), the arguments of `start`."""
    ray = import_ray()
    started = connect(ray, address, workers, cpus_per_actor)
    try:
        from ray.util import ActorPool

        model_path, device, repos, config, _ = init
        shared = ray.put(repos)  # once, not once per actor
        actor = ray.remote(num_cpus=cpus_per_actor, max_restarts=RETRIES,
                           max_task_retries=RETRIES)(_Evaluator)
        pool = ActorPool([actor.remote(start, work, model_path, device, shared, config,
                                       cpus_per_actor) for _ in range(workers)])
        yield from pool.map_unordered(
            lambda a, item: a.group.remote(item[0], item[1], methods, modality, seed),
            list(enumerate(groups)))
    finally:
        if started:
            ray.shutdown()

