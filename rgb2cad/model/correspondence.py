"""3D points of stride-16 cells and their correspondences between two depth views."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from rgb2cad.model.backbones import STRIDE
from rgb2cad.model.encoding import backproject


def cell_points(depth: torch.Tensor, K: torch.Tensor, stride: int = STRIDE):
    """Camera-frame points of each cell, read at the pixel (r*s + s/2, c*s + s/2).

    Args:
        depth: (B, H, W) z-depth; K: (B, 3, 3).
    Returns:
        points_cam (B, h*w, 3) and valid (B, h*w) bool (the pixel has depth), cells row-major.
    """
    points = backproject(depth, K)
    half = stride // 2
    sampled = points[:, half::stride, half::stride][:, : depth.shape[1] // stride,
                                                      : depth.shape[2] // stride]
    b = depth.shape[0]
    points_cam = sampled.reshape(b, -1, 3)
    return points_cam, points_cam[..., 2] > 0


def transform(b_from_a: torch.Tensor, points_a: torch.Tensor) -> torch.Tensor:
    """Apply (B, 4, 4) to (B, N, 3)."""
    return points_a @ b_from_a[:, :3, :3].transpose(1, 2) + b_from_a[:, None, :3, 3]


@dataclass
class Matches:
    """For each cell i of A: its nearest valid cell of B in 3D and how far it is."""

    index_b: torch.Tensor  # (B, N_a) long
    distance: torch.Tensor  # (B, N_a) in units of the object's size
    valid: torch.Tensor  # (B, N_a) bool: A cell valid and the match within the threshold
    points_a: torch.Tensor  # (B, N_a, 3) A cells in A's camera frame, object-size units
    points_b: torch.Tensor  # (B, N_b, 3) B cells in B's camera frame, object-size units
    dist_ab: torch.Tensor  # (B, N_a, N_b) 3D distances, object-size units (inf where invalid)


def match_cells(points_a: torch.Tensor, valid_a: torch.Tensor, points_b: torch.Tensor,
                valid_b: torch.Tensor, b_from_a: torch.Tensor, size: torch.Tensor,
                threshold: float) -> Matches:
    """Nearest-neighbour correspondences of cells from the known relative pose.

    Args:
        points_a, points_b: (B, N, 3) camera-frame cell points; valid_a, valid_b: (B, N).
        b_from_a: (B, 4, 4) = cam_from_obj_b @ inverse(cam_from_obj_a).
        size: (B,) the object's size (bounding-box diagonal) in the same units.
        threshold: largest accepted match distance, as a fraction of the size.
    """
    scale = size.view(-1, 1, 1)
    pa = points_a / scale
    pb = points_b / scale
    pa_in_b = transform(b_from_a, points_a) / scale
    dist = torch.cdist(pa_in_b, pb)
    big = torch.finfo(dist.dtype).max
    dist = dist.masked_fill(~valid_b[:, None, :], big).masked_fill(~valid_a[:, :, None], big)
    distance, index_b = dist.min(dim=2)
    valid = valid_a & (distance < threshold)
    return Matches(index_b, distance, valid, pa, pb, dist.masked_fill(dist >= big, float("inf")))
