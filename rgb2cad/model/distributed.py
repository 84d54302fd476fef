"""Data-parallel training under `torchrun` (DistributedDataParallel): gloo on CPU, nccl on
GPU. One process per device; each takes its share of every global batch, gradients are
averaged across them, and rank 0 alone writes files (docs/scaling.md).

Every loss is a mean of per-image terms and every image draws from its own random stream,
so N processes with batch B/N each compute the gradient of one process with batch B.
"""

from __future__ import annotations

import datetime
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class Context:
    rank: int = 0
    world: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def main(self) -> bool:
        """The process that writes checkpoints, logs and the model."""
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world > 1


def launched_world() -> int:
    """Processes torchrun started (its WORLD_SIZE); 1 outside torchrun."""
    return int(os.environ.get("WORLD_SIZE", "1"))


def start(device: torch.device) -> Context:
    """Join the process group torchrun describes (RANK, WORLD_SIZE, LOCAL_RANK,
    MASTER_ADDR/PORT in the environment); a plain Context outside torchrun. On CUDA each
    process takes the GPU of its LOCAL_RANK."""
    world = launched_world()
    if world == 1:
        return Context(device=device)
    if device.type == "cuda":
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo",
                                timeout=datetime.timedelta(minutes=30))
    return Context(dist.get_rank(), dist.get_world_size(), device)


def stop(context: Context) -> None:
    if context.active and dist.is_initialized():
        dist.destroy_process_group()


def mean_across(context: Context, values: dict[str, float],
                names: tuple[str, ...]) -> dict[str, float]:
    """Each value averaged over the processes that have it (the global batch's loss for the
    log). Every process reduces one vector over the fixed `names` (each a sum and a count),
    so a loss that one process lacks (an image without a cross view) is absent from that
    process's share, never a shorter vector that gloo refuses; names no process has are
    left out. ValueError for a value whose name is not in `names`."""
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise ValueError(f"mean_across: {unknown} not among the reduced names {names}")
    if not context.active or not values:
        return values
    sums = [values.get(n, 0.0) for n in names]
    counts = [float(n in values) for n in names]
    t = torch.tensor([sums, counts], dtype=torch.float64, device=context.device)
    dist.all_reduce(t)
    total, count = t.tolist()
    return {n: s / c for n, s, c in zip(names, total, count, strict=True) if c > 0}


def any_across(context: Context, flag: bool) -> bool:
    """True where any process says so: all stop at the same step (a time budget)."""
    if not context.active:
        return flag
    t = torch.tensor([int(flag)], device=context.device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item())


def barrier(context: Context) -> None:
    if context.active:
        dist.barrier()
