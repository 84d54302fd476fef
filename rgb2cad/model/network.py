"""One branch of the quadruplet network: backbone, keypoint proposal network, descriptors.

    outputs = BranchNet(...)(image)   # image: (B, 3, H, W), H and W multiples of 16
    outputs["logits"]   (B, 2, H/16, W/16)  KPN scores; softmax over dim 1
    outputs["prob"]     (B, H/16, W/16)     keypoint probability of each cell
    outputs["desc"]     (B, D, H/16, W/16)  unit descriptors, RoI-pooled over a box of
                                            `box` pixels centred on each cell
    outputs["features"] (B, C, H/16, W/16)  backbone features
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from rgb2cad.model.backbones import STRIDE, build_backbone


@dataclass(frozen=True)
class NetworkConfig:
    backbone: str = "efficientnet-lite0"
    descriptor_dim: int = 2048  # as in the paper: 512 channels x 2 x 2 RoI bins for VGG16
    roi_box: int = 32  # RoI side in pixels, centred on each stride-16 cell
    roi_bins: int = 2  # RoI pooling output is roi_bins x roi_bins per channel
    kpn_channels: int = 256

    def __post_init__(self) -> None:
        if self.descriptor_dim % (self.roi_bins**2):
            raise ValueError(f"descriptor_dim {self.descriptor_dim} must be a multiple of "
                             f"roi_bins^2 = {self.roi_bins**2}")


def roi_pool_cells(features: torch.Tensor, box: int, bins: int, samples: int = 2) -> torch.Tensor:
    """RoIAlign of a `box` x `box` pixel square centred on every cell of a stride-16 map.

    Each of the bins x bins output cells averages samples x samples bilinear samples (the
    RoIAlign rule). Pixel u lies at feature coordinate (u + 0.5) / 16 - 0.5, so a box centred on
    a cell spans +-box / 32 cells around it.

    Args:
        features: (B, C, h, w).
    Returns:
        (B, C * bins * bins, h, w), channel-major then bin row, bin column.
    """
    b, c, h, w = features.shape
    n = bins * samples
    # Sample offsets in feature cells, e.g. box 32, 2 bins, 2 samples: -0.75, -0.25, 0.25, 0.75.
    offsets = (torch.arange(n, dtype=features.dtype, device=features.device) + 0.5) / n - 0.5
    offsets = offsets * box / STRIDE
    ys = torch.arange(h, dtype=features.dtype, device=features.device)
    xs = torch.arange(w, dtype=features.dtype, device=features.device)
    pooled = []
    for dy in offsets.view(bins, samples):
        row = []
        for dx in offsets.view(bins, samples):
            acc = 0.0
            for oy in dy:
                for ox in dx:
                    gy = (ys + oy + 0.5) / h * 2 - 1  # align_corners=False normalisation
                    gx = (xs + ox + 0.5) / w * 2 - 1
                    grid = torch.stack(torch.meshgrid(gy, gx, indexing="ij")[::-1], dim=-1)
                    acc = acc + F.grid_sample(features, grid.expand(b, h, w, 2),
                                              mode="bilinear", padding_mode="zeros",
                                              align_corners=False)
            row.append(acc / samples**2)
        pooled.append(torch.stack(row, dim=2))  # (B, C, bins, h, w)
    out = torch.stack(pooled, dim=2)  # (B, C, bins, bins, h, w)
    return out.reshape(b, c * bins * bins, h, w)


class BranchNet(nn.Module):
    def __init__(self, config: NetworkConfig, backbone: nn.Module):
        super().__init__()
        self.config = config
        self.backbone = backbone
        c = backbone.out_channels
        self.kpn = nn.Sequential(nn.Conv2d(c, config.kpn_channels, 3, padding=1),
                                 nn.ReLU(inplace=True), nn.Conv2d(config.kpn_channels, 2, 1))
        per_bin = config.descriptor_dim // config.roi_bins**2
        # VGG16 with the paper's sizes pools its 512 channels directly; others project first.
        self.project = nn.Identity() if per_bin == c else nn.Conv2d(c, per_bin, 1)

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        features = self.backbone(image)
        logits = self.kpn(features)
        desc = roi_pool_cells(self.project(features), self.config.roi_box, self.config.roi_bins)
        return {
            "logits": logits,
            "prob": torch.softmax(logits, dim=1)[:, 1],
            "desc": F.normalize(desc, dim=1),
            "features": features,
        }


class QuadrupletNet(nn.Module):
    """Branches A, B, C share `depth_net`; branch D is `rgb_net`, same architecture and
    initialisation, trained separately."""

    def __init__(self, config: NetworkConfig, weights: Path | None = None,
                 pretrained: bool = True):
        super().__init__()
        self.config = config
        self.depth_net = BranchNet(config, build_backbone(config.backbone, weights, pretrained))
        self.rgb_net = copy.deepcopy(self.depth_net)
