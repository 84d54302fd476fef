"""Network inputs: depth as surface normals, RGB as ImageNet-normalised colour.

Depth is encoded as camera-frame surface normals (3 channels, each in [-1, 1], 0 on the
background). Normals do not change with the object's distance or units, are defined for any
depth map (rendered or from a sensor), and relate to shading, which is what an RGB photo shows
of a textureless shape.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Camera-frame points (B, H, W, 3) of z-depth maps (B, H, W) with intrinsics (B, 3, 3)."""
    b, h, w = depth.shape
    v, u = torch.meshgrid(torch.arange(h, dtype=depth.dtype, device=depth.device),
                          torch.arange(w, dtype=depth.dtype, device=depth.device), indexing="ij")
    fx, fy = K[:, 0, 0].view(b, 1, 1), K[:, 1, 1].view(b, 1, 1)
    cx, cy = K[:, 0, 2].view(b, 1, 1), K[:, 1, 2].view(b, 1, 1)
    x = (u - cx) / fx * depth
    y = (v - cy) / fy * depth
    return torch.stack([x, y, depth], dim=-1)


def depth_to_normals(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Surface normals (B, 3, H, W) of depth maps (B, H, W), facing the camera; 0 where the
    pixel or a neighbour it needs has no depth."""
    points = backproject(depth, K)
    valid = depth > 0
    pad_p = F.pad(points.permute(0, 3, 1, 2), (1, 1, 1, 1), mode="replicate")
    pad_v = F.pad(valid.float().unsqueeze(1), (1, 1, 1, 1)).bool()
    du = pad_p[:, :, 1:-1, 2:] - pad_p[:, :, 1:-1, :-2]
    dv = pad_p[:, :, 2:, 1:-1] - pad_p[:, :, :-2, 1:-1]
    ok = valid & pad_v[:, 0, 1:-1, 2:] & pad_v[:, 0, 1:-1, :-2] & pad_v[:, 0, 2:, 1:-1] \
        & pad_v[:, 0, :-2, 1:-1]
    normals = torch.cross(du, dv, dim=1)
    normals = F.normalize(normals, dim=1, eps=1e-12)
    # Face the camera: the normal points against the viewing ray (negative z for a point ahead).
    flip = torch.where((normals * points.permute(0, 3, 1, 2)).sum(1, keepdim=True) > 0, -1.0, 1.0)
    return normals * flip * ok.unsqueeze(1)


def encode_depth(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Network input (B, 3, H, W) of depth maps (B, H, W) in any units."""
    return depth_to_normals(depth, K)


def encode_rgb(rgb: torch.Tensor) -> torch.Tensor:
    """Network input (B, 3, H, W) of uint8 images (B, H, W, 3)."""
    x = rgb.permute(0, 3, 1, 2).float() / 255.0
    mean = torch.tensor(IMAGENET_MEAN, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=x.device).view(1, 3, 1, 1)
    return (x - mean) / std
