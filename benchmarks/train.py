"""Training speed: quadruplet steps per second and peak memory per backbone.

    python benchmarks/train.py [--size 224] [--batch 4] [--steps 5] [--backbones tiny ...]

Renders a small cache of built-in objects (depth grid and colour views) once, then for each
backbone times full training steps (all four branches, every loss, backward, Adam) in the
joint phase, on the CPU and, when one is present, on the GPU. Peak memory is the process's
resident-set peak (CPU) or torch's allocator peak (GPU).
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import torch

from rgb2cad.model.data import QuadrupletDataset, SyntheticRGBD
from rgb2cad.model.network import NetworkConfig, QuadrupletNet
from rgb2cad.model.train import TrainConfig, set_training, train_step
from rgb2cad.pipeline.render import RenderOptions, render_cache
from rgb2cad.pipeline.render.appearance import RGBDConfig
from rgb2cad.pipeline.render.builtin_objects import write_builtin_objects
from rgb2cad.pipeline.render.config import RenderConfig


def steps_per_second(cache: Path, backbone: str, size: int, batch: int, steps: int,
                     device: torch.device) -> tuple[float, float]:
    config = TrainConfig(batch=batch, size=size, network=NetworkConfig(backbone=backbone))
    net = QuadrupletNet(config.network, pretrained=backbone != "vgg16").to(device)
    set_training(net, True)
    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr)
    ds = QuadrupletDataset(cache, size, batch * (steps + 1), rgbd=SyntheticRGBD(cache))
    loader = torch.utils.data.DataLoader(ds, batch_size=batch, num_workers=2)
    generator = torch.Generator()
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    times = []
    for i, batch_cpu in enumerate(loader):
        b = {k: (v.to(device, torch.float32) if v.is_floating_point() else v.to(device))
             for k, v in batch_cpu.items()}
        start = time.perf_counter()
        optimizer.zero_grad(set_to_none=True)
        losses = train_step(net, b, config, "joint", generator)
        losses["total_loss"].backward()
        optimizer.step()
        if device.type == "cuda":
            torch.cuda.synchronize()
        if i > 0:  # the first step warms up allocators and kernels
            times.append(time.perf_counter() - start)
    if device.type == "cuda":
        peak = torch.cuda.max_memory_allocated() / 2**30
    else:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    return len(times) / sum(times), peak


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=224)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--backbones", nargs="+", default=["tiny", "efficientnet-lite0", "vgg16"])
    args = parser.parse_args()
    devices = [torch.device("cpu")] + ([torch.device("cuda")] if torch.cuda.is_available() else [])
    with tempfile.TemporaryDirectory() as tmp:
        cad = write_builtin_objects(Path(tmp) / "cad", ["chair", "mug"])
        cache = Path(tmp) / "cache"
        render_cache(cad, cache, RenderConfig(az_step_deg=30, el_step_deg=30, size=args.size),
                     RenderOptions(progress=False),
                     rgbd=RGBDConfig(views=8, size=args.size, samples=4))
        print(f"quadruplet steps (4 branches, batch {args.batch}, {args.size} px), "
              f"torch {torch.__version__}, {torch.get_num_threads()} CPU threads")
        for device in devices:
            for backbone in args.backbones:
                rate, peak = steps_per_second(cache, backbone, args.size, args.batch,
                                              args.steps, device)
                unit = "GiB GPU" if device.type == "cuda" else "GiB RSS (process peak)"
                print(f"{device.type:4s} {backbone:18s} {rate:7.2f} steps/s "
                      f"({1 / rate:6.2f} s/step), peak {peak:.2f} {unit}")


if __name__ == "__main__":
    main()
