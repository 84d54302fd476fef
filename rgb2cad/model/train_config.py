"""The training run's settings (`rgb2cad train`'s options) and the steps `--steps auto` picks."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field

import torch

from rgb2cad.model.network import NetworkConfig
from rgb2cad.model.objectives import ObjectiveConfig

MODES = ("alternate", "joint", "baseline-a", "zdda")

# `--steps auto`: the README's 700 steps up to AUTO_FLOOR_OBJECTS models, then as many steps
# an object as they had (about 32), rounded up to 100. On LM-O's real photos 22 objects kept
# the 8 objects' accuracy at 700 steps, and 1400 gained nothing (docs/benchmarks.md,
# "Catalogue size and training steps"); beyond 22 objects the rule is not measured.
AUTO_FLOOR = 700
AUTO_FLOOR_OBJECTS = 22


def auto_steps(num_objects: int) -> int:
    """The training steps of a catalogue of `num_objects` models under `--steps auto`."""
    if num_objects < 1:
        raise ValueError(f"a catalogue needs at least one object, got {num_objects}")
    share = AUTO_FLOOR * max(num_objects, AUTO_FLOOR_OBJECTS) / AUTO_FLOOR_OBJECTS
    return math.ceil(round(share, 6) / 100) * 100


@dataclass(frozen=True)
class TrainConfig:
    mode: str = "alternate"
    # An int, or "auto": auto_steps of the cache's catalogue, fixed when the run starts
    # (config.json records the number).
    steps: int | str = "auto"
    # Lengths of the alternate schedule's three phases, as fractions of `steps`.
    phases: tuple[float, float, float] = (0.4, 0.3, 0.3)
    batch: int = 4
    size: int = 224  # network input side, px (multiple of 16)
    lr: float = 3e-4  # Adam; the paper's 0.001 (optimiser unstated) did worse here (docs)
    weights: str | None = None  # backbone weights file (vgg16: torchvision's ImageNet)
    # A trained run (RUN or RUN/model.pt) whose weights start this one, in place of ImageNet's:
    # fine-tuning on a grown catalogue. Its network options replace `network`.
    init: str | None = None
    lambdas: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)  # triplet, rel, l2, cons
    mask_weight: float = 0.25
    # Cross-view transfer (beyond the paper): posed colour views also teach D to match the
    # depth descriptors of a nearby grid view, as estimation matches photos to other views.
    cross_view: bool = True
    cross_weight: float = 1.0
    rgbd: str = "synthetic"  # synthetic | folder:DIR | pix3d:DIR
    device: str = "auto"
    seed: int = 0
    workers: int = 2  # data-loader processes
    checkpoint_every: int = 50
    network: NetworkConfig = field(default_factory=NetworkConfig)
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"--mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.size % 16 or self.size < 32:
            raise ValueError(f"--size must be a multiple of 16 and >= 32, got {self.size}")
        if self.steps != "auto" and (not isinstance(self.steps, int) or self.steps < 1):
            raise ValueError(f"--steps must be a positive number or auto, got {self.steps!r}")
        if self.batch < 1:
            raise ValueError("--batch must be positive")

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True, indent=1)

    def phase(self, step: int) -> str:
        """'depth', 'transfer' or 'joint': which losses train at `step` (0-based)."""
        if self.mode == "joint":
            return "joint"
        if self.mode == "baseline-a":
            return "depth"
        if self.mode == "zdda":
            return "zdda"
        ends = torch.tensor(self.phases).cumsum(0) / sum(self.phases) * self.steps
        return "depth" if step < ends[0] else ("transfer" if step < ends[1] else "joint")
