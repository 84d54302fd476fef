"""Model runs on disk: RUN/model.pt (trained weights) and RUN/checkpoint.pt (to resume).

Both are torch files of plain tensors and JSON strings, loaded with weights_only=True.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import torch

from rgb2cad.cache.atomic import atomic_path
from rgb2cad.model.network import NetworkConfig, QuadrupletNet

MODEL_NAME = "model.pt"
CHECKPOINT_NAME = "checkpoint.pt"
MODEL_FORMAT = "rgb2cad-model/1"


def save_atomic(obj: dict, path: Path) -> None:
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def save_model(run_dir: Path, net: QuadrupletNet, rgb_branch: str, train_config_json: str) -> Path:
    """Write RUN/model.pt. `rgb_branch` names the network applied to photos: 'rgb_net'
    (branch D) or 'depth_net' (baseline A)."""
    path = Path(run_dir) / MODEL_NAME
    save_atomic({"format": MODEL_FORMAT,
                 "network_config": json.dumps(dataclasses.asdict(net.config)),
                 "train_config": train_config_json, "rgb_branch": rgb_branch,
                 "state_dict": net.state_dict()}, path)
    return path


@dataclasses.dataclass
class LoadedModel:
    net: QuadrupletNet
    rgb_branch: str
    train_config: dict
    path: Path

    @property
    def depth_net(self):
        return self.net.depth_net

    @property
    def photo_net(self):
        """The branch applied to RGB photos at test time."""
        return getattr(self.net, self.rgb_branch)


def load_model(run: Path, device: str = "cpu") -> LoadedModel:
    """Load RUN/model.pt (or a model.pt path). Raises FileNotFoundError naming the fix."""
    run = Path(run)
    path = run / MODEL_NAME if run.is_dir() else run
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no trained model; run `rgb2cad train --out {run}`")
    try:
        blob = torch.load(path, map_location=device, weights_only=True)
        found = blob.get("format")
    except Exception as exc:
        raise ValueError(f"{path}: not an rgb2cad model ({type(exc).__name__}); "
                         "train one with `rgb2cad train`") from None
    if found != MODEL_FORMAT:
        raise ValueError(f"{path}: a model of format {found}, and this rgb2cad reads "
                         f"{MODEL_FORMAT}; train it again with `rgb2cad train`")
    try:
        config = NetworkConfig(**json.loads(blob["network_config"]))
        net = QuadrupletNet(config, pretrained=False)
        net.load_state_dict(blob["state_dict"])
    except Exception as exc:
        raise ValueError(f"{path}: its weights do not fit its network ({type(exc).__name__}); "
                         "train it again with `rgb2cad train`") from None
    net.to(device).eval()
    return LoadedModel(net, blob["rgb_branch"], json.loads(blob["train_config"]), path)


def model_sha256(model: LoadedModel) -> str:
    """The SHA-256 of the model file: what a repository records of the model it came from."""
    return hashlib.sha256(model.path.read_bytes()).hexdigest()
