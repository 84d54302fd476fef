"""Shading agreement (beyond the paper): how far the surface normals of a model at a pose
explain the photo's colours inside its silhouette. A textureless object under a light shows
its shape by its shading, which a pose turned end for end or rolled about its axis gets
wrong even where its outline is nearly the right one's."""

from __future__ import annotations

import cv2
import numpy as np


def camera_normals(depth: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit surface normals (H, W, 3) in the camera frame of a z-depth map (H, W) with
    intrinsics K (3, 3), from central differences of the back-projected points, and where
    they are valid (H, W) bool: a pixel whose four neighbours are covered (0: not seen).
    The normals face the camera (negative z) for a surface seen from its front. These are
    the depth branch's normals (model.encoding.depth_to_normals) in numpy: the estimate
    draws them for every pose it shades, and torch took 4.6 ms a 128 px map, numpy 1.8."""
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    points = np.stack([(u - K[0, 2]) / K[0, 0] * depth, (v - K[1, 2]) / K[1, 1] * depth,
                       depth], axis=-1)
    du = np.zeros_like(points)
    dv = np.zeros_like(points)
    du[:, 1:-1] = points[:, 2:] - points[:, :-2]
    dv[1:-1] = points[2:] - points[:-2]
    normals = np.cross(dv, du)  # u right, v down: towards the camera
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True) + 1e-12
    seen = depth > 0
    valid = np.zeros_like(seen)
    valid[1:-1, 1:-1] = (seen[1:-1, 1:-1] & seen[1:-1, 2:] & seen[1:-1, :-2]
                         & seen[2:, 1:-1] & seen[:-2, 1:-1])
    return normals, valid


def shading_agreement(image: np.ndarray, depth: np.ndarray, K: np.ndarray,
                      visible: np.ndarray | None = None, erode_px: int = 2,
                      min_pixels: int = 50) -> float:
    """R^2 of the least-squares fit of the colours (H, W, C) by an affine function of the
    normals of the depth map (H, W) seen through K (3, 3), per channel (a distant light and
    an ambient term: colour = a + b . n). Without `visible`, over the pixels where the
    normals are valid at least erode_px inside the silhouette (its rim mixes object and
    background). With `visible` (H, W) bool (a detector's mask, which occluders do not
    enter), over the mask's pixels at least erode_px inside it, those the silhouette does
    not cover counting as unexplained: a pose is not rewarded for a smaller silhouette that
    sees only the smooth middle of the object. In [0, 1]; 0 where fewer than min_pixels are
    explained or the colours do not vary."""
    normals, valid = camera_normals(depth, K)
    kernel = np.ones((2 * erode_px + 1,) * 2, np.uint8)
    if visible is None:
        region = cv2.erode(valid.astype(np.uint8), kernel) > 0 if erode_px > 0 else valid
        covered = region
    else:
        region = cv2.erode(visible.astype(np.uint8), kernel) > 0 if erode_px > 0 else visible
        covered = region & valid
    count = int(covered.sum())
    if count < min_pixels:
        return 0.0
    colours = image[region].reshape(int(region.sum()), -1).astype(np.float64)
    total = float(((colours - colours.mean(axis=0)) ** 2).sum())
    if total <= 1e-9:
        return 0.0
    seen = image[covered].reshape(count, -1).astype(np.float64)
    design = np.concatenate([np.ones((count, 1)), normals[covered]], axis=1)
    coef, *_ = np.linalg.lstsq(design, seen, rcond=None)
    explained_residual = float(((seen - design @ coef) ** 2).sum())
    # The uncovered pixels' spread about the region's mean stays unexplained.
    rest = image[region & ~covered].reshape(-1, colours.shape[1]).astype(np.float64)
    unexplained = float(((rest - colours.mean(axis=0)) ** 2).sum())
    return float(np.clip(1.0 - (explained_residual + unexplained) / total, 0.0, 1.0))
