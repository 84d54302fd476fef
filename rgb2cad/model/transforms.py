"""Batched rigid-transform helpers in torch (the numpy versions are in rgb2cad.geometry)."""

from __future__ import annotations

import torch


def invert_pose(b_from_a: torch.Tensor) -> torch.Tensor:
    """Inverse (B, 4, 4) of rigid transforms (B, 4, 4)."""
    rot_t = b_from_a[:, :3, :3].transpose(1, 2)
    out = torch.zeros_like(b_from_a)
    out[:, :3, :3] = rot_t
    out[:, :3, 3] = -(rot_t @ b_from_a[:, :3, 3:4]).squeeze(-1)
    out[:, 3, 3] = 1.0
    return out
