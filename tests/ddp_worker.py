"""Run by tests/test_scale_out.py under torchrun: one process of a data-parallel training run
that writes, per step, its own weights' checksums to OUT/weights-RANK.json; or, as
`ddp_worker.py mean OUT`, one process's losses reduced by distributed.mean_across, written to
OUT/mean-RANK.json (rank 0 has a loss that rank 1 lacks)."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import torch

from rgb2cad.model.network import NetworkConfig
from rgb2cad.model.train import TrainConfig, train


def checksums(net: torch.nn.Module) -> list[float]:
    """Sum, sum of squares and the first values of the flattened weights: equal lists,
    equal weights, to float64."""
    flat = torch.cat([p.detach().double().flatten() for p in net.parameters()])
    return [float(flat.sum()), float((flat * flat).sum()), *flat[:8].tolist()]


def main(cache: str, run: str, steps: int, stop_after: int) -> None:
    config = TrainConfig(mode="joint", steps=steps, batch=4, size=64, workers=0, device="cpu",
                         network=NetworkConfig(backbone="tiny", descriptor_dim=64))
    seen = []
    train(Path(cache), Path(run), config, progress=False, stop_after=stop_after,
          on_step=lambda step, net: seen.append([step, *checksums(net)]))
    rank = os.environ.get("RANK", "0")
    (Path(run) / f"weights-{rank}.json").write_text(json.dumps(seen))


def mean(out: str) -> None:
    from rgb2cad.model import distributed

    context = distributed.start(torch.device("cpu"))
    values = ({"total_loss": 1.0, "cross_view_loss": 0.5} if context.rank == 0
              else {"total_loss": 3.0})
    reduced = distributed.mean_across(context, values, ("cross_view_loss", "mask_loss",
                                                        "total_loss"))
    Path(out).mkdir(parents=True, exist_ok=True)
    (Path(out) / f"mean-{context.rank}.json").write_text(json.dumps(reduced))
    distributed.stop(context)


if __name__ == "__main__":
    if sys.argv[1] == "mean":
        mean(sys.argv[2])
    else:
        main(sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
