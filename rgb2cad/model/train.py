"""`rgb2cad train`: the quadruplet network on a render cache (the paper's section 3).

Modes:
- alternate (the paper's schedule): (1) L_triplet + L_rel_pose + mask on A, B; (2) branch D
  alone with L_local_l2 + L_consistency, the depth network frozen; (3) everything jointly.
- joint: every loss from the first step.
- baseline-a: the depth network alone (L_triplet + L_rel_pose + mask); photos go through it.
- zdda: only L_local_l2, on every cell; the depth network stays as initialised.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch

from rgb2cad.model import distributed
from rgb2cad.model.backbones import WeightsError
from rgb2cad.model.checkpoint import (
    CHECKPOINT_NAME,
    MODEL_NAME,
    load_model,
    save_atomic,
    save_model,
)
from rgb2cad.model.data import DataError, QuadrupletDataset, catalogue_size, rgbd_source
from rgb2cad.model.encoding import encode_depth, encode_rgb
from rgb2cad.model.network import QuadrupletNet
from rgb2cad.model.objectives import (
    cross_view_loss,
    depth_pair_losses,
    keypoints_on_object,
    transfer_losses,
)
from rgb2cad.model.plots import plot_losses
from rgb2cad.model.train_config import MODES, TrainConfig, auto_steps  # noqa: F401 (API)

log = logging.getLogger(__name__)
class TrainError(RuntimeError):
    """A run that cannot start; the message names the file and the fix."""


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise TrainError("--device cuda: no CUDA device is available; use --device cpu")
    return torch.device(name)


def set_training(module: torch.nn.Module, training: bool) -> None:
    """Train or eval mode, with every BatchNorm kept in eval mode (frozen statistics).

    With batches of a few images, and depth backgrounds of exact zeros, batch statistics
    differ from the running ones so much that a network trained on the former computed other
    keypoints and descriptors in eval mode (background cells' keypoint probability 0.00 in
    train mode, 0.79 in eval mode): frozen statistics make training and use agree.
    """
    module.train(training)
    for m in module.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.eval()


def _to_device(batch: dict, device: torch.device) -> dict:
    return {k: (v.to(device, torch.float32) if v.is_floating_point() else v.to(device))
            for k, v in batch.items()}


def _worker_init(_: int) -> None:
    import cv2

    cv2.setNumThreads(1)  # the loader's processes share the cores with training


# Every value train_step may return, in the order the log is reduced across processes.
LOGGED = ("triplet_loss", "rel_pose_loss", "mask_loss", "keypoints_on_object",
          "local_l2_loss", "consistency_loss", "cross_view_loss", "total_loss")


def train_step(net: QuadrupletNet, batch: dict, config: TrainConfig, phase: str,
               generator: torch.Generator | list[torch.Generator]) -> dict[str, torch.Tensor]:
    """Losses of one step (before backward). Keys end in `_loss`; `total_loss` is L_all.
    `generator`: one random stream for the batch, or one per image (sample_generators)."""
    l1, l2, l3, l4 = config.lambdas
    losses: dict[str, torch.Tensor] = {}
    out_a = None
    if phase in ("depth", "joint"):
        n = batch["depth_a"].shape[0]
        enc = encode_depth(torch.cat([batch["depth_a"], batch["depth_b"]]),
                           torch.cat([batch["K_a"], batch["K_b"]]))
        out = net.depth_net(enc)
        out_a = {k: v[:n] for k, v in out.items()}
        out_b = {k: v[n:] for k, v in out.items()}
        losses.update(depth_pair_losses(out_a, out_b, batch, config.objective, generator))
        with torch.no_grad():
            losses["keypoints_on_object"] = keypoints_on_object(out_a["prob"], batch["depth_a"])
    if phase in ("transfer", "joint", "zdda"):
        cross = (config.cross_view and phase != "zdda" and "cross" in batch
                 and bool(batch["cross"].any()))
        was_training = net.depth_net.training
        net.depth_net.eval()  # C is the teacher: no dropout-like randomness, no gradient
        with torch.no_grad():
            if cross and out_a is None:  # A's descriptors are the cross-view targets
                n = batch["depth_c"].shape[0]
                out = net.depth_net(encode_depth(torch.cat([batch["depth_c"], batch["depth_a"]]),
                                                 torch.cat([batch["K_c"], batch["K_a"]])))
                out_c = {k: v[:n] for k, v in out.items()}
                out_a = {k: v[n:] for k, v in out.items()}
            else:
                out_c = net.depth_net(encode_depth(batch["depth_c"], batch["K_c"]))
        set_training(net.depth_net, was_training)
        out_d = net.rgb_net(encode_rgb(batch["rgb_d"]))
        transfer = transfer_losses(out_c, out_d, config.objective, all_cells=phase == "zdda")
        if phase == "zdda":
            transfer.pop("consistency_loss")
        if cross:
            keep = batch["cross"].view(-1)
            kept = [g for g, k in zip(generator, keep.tolist(), strict=True) if k] \
                if isinstance(generator, list) else generator
            # A mean over the whole batch, images without a cross view adding 0: a mean of
            # per-image terms, as every loss here (see distributed).
            transfer["cross_view_loss"] = cross_view_loss(
                {k: v[keep] for k, v in out_d.items()}, {k: v[keep] for k, v in out_a.items()},
                {k: v[keep] for k, v in batch.items()}, config.objective, kept
            ) * keep.float().mean()
        losses.update(transfer)
    total = 0.0
    weights = {"triplet_loss": l1, "rel_pose_loss": l2, "local_l2_loss": l3,
               "consistency_loss": l4, "mask_loss": config.mask_weight,
               "cross_view_loss": config.cross_weight}
    for name, value in losses.items():
        if name in weights:
            total = total + weights[name] * value
    losses["total_loss"] = total
    return losses


def sample_generators(batch: dict, seed: int) -> list[torch.Generator]:
    """One random stream per image of the batch, seeded by its sample index: the same
    whichever process, batch or resumed run draws it."""
    return [torch.Generator().manual_seed(seed * 1_000_003 + int(i)) for i in batch["index"]]


class _Step(torch.nn.Module):
    """train_step as a module's forward, so that DistributedDataParallel sees it."""

    def __init__(self, net: QuadrupletNet, config: TrainConfig):
        super().__init__()
        self.net, self.config = net, config

    def forward(self, batch: dict, phase: str, generators: list[torch.Generator]) -> dict:
        return train_step(self.net, batch, self.config, phase, generators)


def _read_log(path: Path, upto: int) -> list[str]:
    """Lines of log.jsonl for steps below `upto` (a resumed run rewrites the rest)."""
    if not path.is_file():
        return []
    lines = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["step"] < upto:
                lines.append(line)
        except (ValueError, KeyError):
            break  # a line cut by a kill
    return lines


@dataclass
class TrainSummary:
    model_path: Path  # RUN/model.pt, for export and estimate
    steps: int  # the step the run ended at (config.steps, or earlier at a time budget)
    seconds: float  # this process's training time


def _resume(net, optimizer, checkpoint_path: Path, config: TrainConfig, device,
            run_dir: Path, resume: bool) -> int:
    """Load the checkpoint into net and optimizer where resuming; the step to start at."""
    if resume and checkpoint_path.exists():
        try:
            state = torch.load(checkpoint_path, map_location=device, weights_only=True)
            saved = json.loads(state["config"])
        except Exception as exc:
            raise TrainError(f"{checkpoint_path}: unreadable checkpoint ({type(exc).__name__});"
                             " delete it to start the run over") from None
        network = dataclasses.asdict(config.network)
        if saved.get("network") != network:
            raise TrainError(f"{checkpoint_path}: a checkpoint of another network "
                             f"({_network_text(saved.get('network'))}, not "
                             f"{_network_text(network)}); resume with its options or give "
                             "another --out")
        if state["config"] != config.to_json():
            log.warning("resuming with a config that differs from the checkpoint's")
        net.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        log.info("resuming %s at step %d", run_dir, int(state["step"]))
        return int(state["step"])
    if resume:
        log.warning("%s: nothing to resume; starting a new run", run_dir)
    return 0


def _network_text(network: dict | None) -> str:
    network = network or {}
    return (f"--backbone {network.get('backbone')}, "
            f"--descriptor-dim {network.get('descriptor_dim')}")


def train(cache_dir: Path, run_dir: Path, config: TrainConfig, resume: bool = False,
          progress: bool = True, stop_after: int | None = None,
          max_seconds: float | None = None,
          on_step: Callable[[int, QuadrupletNet], None] | None = None) -> TrainSummary:
    """Train and write RUN/{config.json, log.jsonl, checkpoint.pt, model.pt, losses.png}.
    `stop_after` ends the run early at that step, as an interruption would (the checkpoint
    is written; `resume` continues it exactly); `max_seconds` ends it once that much time
    has passed (a time budget); `on_step(step, net)` runs after each step's update. Under
    torchrun, one process of a data-parallel run (distributed): `config.batch` is the
    global batch, split across the processes."""
    from tqdm import tqdm

    run_dir = Path(run_dir)
    checkpoint_path = run_dir / CHECKPOINT_NAME
    if checkpoint_path.exists() and not resume:
        raise TrainError(f"{run_dir}: holds a run already; pass --resume to continue it or "
                         "choose another --out")
    config, init_net = _settled(config, cache_dir)
    device = resolve_device(config.device)
    world = distributed.launched_world()
    if config.batch % world:
        raise TrainError(f"--batch {config.batch} (the global batch) does not split into "
                         f"{world} processes; give a multiple of {world}")
    context = distributed.start(device)
    device = context.device
    torch.manual_seed(config.seed)
    net, dataset = _network_and_data(cache_dir, config, init_net,
                                     resuming=resume and checkpoint_path.exists())
    net.to(device)
    set_training(net, True)
    optimizer = torch.optim.Adam(net.parameters(), lr=config.lr)
    start = _resume(net, optimizer, checkpoint_path, config, device, run_dir, resume)
    step_module, built_for = None, None
    log_path = run_dir / "log.jsonl"
    if context.main:
        _start_files(run_dir, config, start)
    loader = _loader(dataset, config, start, context)
    bar = tqdm(total=config.steps, initial=start, unit="step",
               disable=not progress or not context.main, dynamic_ncols=True)
    t0 = time.perf_counter()
    step = start - 1
    with open(log_path, "a") if context.main else contextlib.nullcontext() as log_file:
        for step, batch in enumerate(loader, start=start):
            phase = config.phase(step)
            generators = sample_generators(batch, config.seed)  # resumable sampling
            batch = _to_device(batch, device)
            if phase != built_for:  # each phase its own search for unused parameters
                step_module, built_for = _step_module(net, config, context, phase), phase
            optimizer.zero_grad(set_to_none=True)
            losses = step_module(batch, phase, generators)
            if losses["total_loss"].requires_grad:
                losses["total_loss"].backward()
                optimizer.step()
            if on_step is not None:
                on_step(step, net)
            values = distributed.mean_across(
                context, {k: float(v.detach()) for k, v in losses.items()}, LOGGED)
            _report(log_file, bar, {"step": step, "phase": phase,
                                    "seconds": time.perf_counter() - t0, **values})
            stopping = stop_after is not None and step + 1 >= stop_after
            if max_seconds is not None and time.perf_counter() - t0 > max_seconds:
                log.info("time budget reached at step %d of %d", step + 1, config.steps)
                stopping = True
            # Every process stops at the step where any reached the time budget.
            stopping = distributed.any_across(context, stopping)
            last = (step + 1) % config.checkpoint_every == 0 or step + 1 == config.steps
            if context.main and (last or stopping):
                save_atomic({"model": net.state_dict(), "optimizer": optimizer.state_dict(),
                             "step": step + 1, "config": config.to_json()}, checkpoint_path)
            if stopping:
                break
    bar.close()
    model_path = run_dir / MODEL_NAME
    if context.main:
        model_path = save_model(run_dir, net, "depth_net" if config.mode == "baseline-a"
                                else "rgb_net", config.to_json())
        plot_losses(log_path, run_dir / "losses.png")
    distributed.barrier(context)  # every process returns once the model is written
    distributed.stop(context)
    return TrainSummary(model_path, step + 1, time.perf_counter() - t0)


def _start_files(run_dir: Path, config: TrainConfig, start: int) -> None:
    """config.json written, log.jsonl cut to the steps before `start` (a resumed run
    rewrites the rest)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(config.to_json() + "\n")
    log_path = run_dir / "log.jsonl"
    log_path.write_text("".join(line + "\n" for line in _read_log(log_path, start)))


def _settled(config: TrainConfig, cache_dir: Path) -> tuple[TrainConfig, QuadrupletNet | None]:
    """The config with `steps` a number (--steps auto counts the catalogue) and, with
    --init, the init run's network options; the init run's network (None without --init)."""
    if config.steps == "auto":
        config = dataclasses.replace(config, steps=auto_steps(_catalogue_size(cache_dir)))
        log.info("--steps auto: %d steps for this catalogue", config.steps)
    return _init_from(config) if config.init else (config, None)


def _init_from(config: TrainConfig) -> tuple[TrainConfig, QuadrupletNet]:
    """--init RUN: the config with RUN's network options (the ones that fit its weights)
    and RUN's trained network."""
    try:
        loaded = load_model(Path(config.init))
    except FileNotFoundError:
        raise TrainError(f"--init {config.init}: no trained model (model.pt) there; give a "
                         "run folder that `rgb2cad train` wrote") from None
    except ValueError as exc:
        raise TrainError(f"--init: {exc}") from None
    if loaded.net.config != config.network:
        log.info("--init %s: its network options replace the given ones (%s)", config.init,
                 _network_text(dataclasses.asdict(loaded.net.config)))
        config = dataclasses.replace(config, network=loaded.net.config)
    return config, loaded.net


def _catalogue_size(cache_dir: Path) -> int:
    try:
        return catalogue_size(cache_dir)
    except (ValueError, FileNotFoundError) as exc:  # DataError, or a damaged index
        raise TrainError(str(exc)) from None


def _network_and_data(cache_dir: Path, config: TrainConfig, init_net: QuadrupletNet | None,
                      resuming: bool):
    """The network (--init's trained one, else ImageNet's weights, or none where the
    checkpoint's come next) and the quadruplets."""
    try:
        weights = Path(config.weights) if config.weights else None
        net = init_net if init_net is not None else \
            QuadrupletNet(config.network, weights, pretrained=not resuming)
        rgbd = None if config.mode == "baseline-a" else rgbd_source(config.rgbd, cache_dir)
        dataset = QuadrupletDataset(cache_dir, config.size, config.steps * config.batch,
                                    config.seed, rgbd, cross_view=config.cross_view)
    except (WeightsError, DataError, FileNotFoundError) as exc:
        raise TrainError(str(exc)) from None
    return net, dataset


def _step_module(net: QuadrupletNet, config: TrainConfig, context,
                 phase: str) -> torch.nn.Module:
    """train_step as a module; under torchrun wrapped in DistributedDataParallel, which
    averages the gradients across the processes in backward. Only the depth phase (branch
    D idle) and the transfer and zdda phases (the depth network frozen) leave parameters
    without a gradient, which DDP must then search for at every step; a joint step gives
    every parameter one (test_a_joint_step_gives_every_parameter_a_gradient)."""
    module = _Step(net, config)
    if not context.active:
        return module
    device = context.device
    return torch.nn.parallel.DistributedDataParallel(
        module, device_ids=[device.index] if device.type == "cuda" else None,
        find_unused_parameters=phase != "joint")


def _loader(dataset, config: TrainConfig, start: int, context):
    """Batches of the steps from `start` on; under torchrun this process's share of each
    global batch (unshuffled, every world-th sample: together one global batch a step)."""
    subset = torch.utils.data.Subset(
        dataset, list(range(start * config.batch, config.steps * config.batch)))
    sampler = (torch.utils.data.DistributedSampler(subset, context.world, context.rank,
                                                   shuffle=False) if context.active else None)
    return torch.utils.data.DataLoader(
        subset, batch_size=config.batch // context.world, shuffle=False, sampler=sampler,
        num_workers=config.workers, worker_init_fn=_worker_init,
        persistent_workers=False, drop_last=False)


def _report(log_file, bar, record: dict) -> None:
    """One step's line in log.jsonl (rank 0: log_file not None) and the progress bar."""
    if log_file is not None:
        log_file.write(json.dumps(record) + "\n")
        log_file.flush()
    bar.update(1)
    bar.set_postfix({k.removesuffix("_loss"): f"{v:.3f}" for k, v in record.items()
                     if k.endswith("_loss")}, refresh=False)

