"""Run by tests/test_scale_out.py under torchrun: one process of a data-parallel training run
that writes, per step, its own weights' checksums to OUT/weights-RANK.json."""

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


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
