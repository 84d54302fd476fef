"""Shading agreement (beyond the paper): how far the surface normals of a model at a pose
explain the photo's colours inside its silhouette. A textureless object under a light shows
its shape by its shading, which a pose turned end for end or rolled about its axis gets
wrong even where its outline is nearly the right one's."""

from __future__ import annotations

import cv2
import numpy as np

from rgb2cad.geometry.shading_kernels import shading_sums


def shading_region(base: np.ndarray, erode_px: int = 2) -> np.ndarray:
    """The pixels (H, W) bool at least erode_px inside base (H, W) bool (a detector's mask
    or a silhouette: their rim mixes object and background), which shading_agreement
    compares."""
    if erode_px <= 0:
        return base.astype(bool)
    kernel = np.ones((2 * erode_px + 1,) * 2, np.uint8)
    return cv2.erode(base.astype(np.uint8), kernel) > 0


def shading_agreement(image: np.ndarray, depth: np.ndarray, K: np.ndarray,
                      visible: np.ndarray | None = None, erode_px: int = 2,
                      min_pixels: int = 50, region: np.ndarray | None = None,
                      order: int = 1) -> float:
    """R^2 of the least-squares fit of the colours (H, W, C) by the spherical harmonics of
    the normals of the depth map (H, W) seen through K (3, 3) up to `order`, per channel:
    order 1 is an affine function (a distant light and an ambient term: colour = a + b . n),
    order 2 adds the five quadratic terms, which a diffuse surface's irradiance under any
    distant lighting nearly lies in (geometry.shading_kernels). It runs over
    shading_region of `visible` (H, W) bool (a detector's mask) or, without one, of the
    depth's silhouette; or over `region` (H, W) bool where the caller has it (with a mask
    it does not depend on the pose). The normals are central differences of the
    back-projected depth, valid where a pixel and its four neighbours are seen (the depth
    branch's, model.encoding). The region's pixels without a valid normal count as
    unexplained: with a detector's mask, which occluders do not enter, a pose is not
    rewarded for a smaller silhouette that sees only the smooth middle of the object. In
    [0, 1]; 0 where fewer than min_pixels are explained or the colours do not vary."""
    if order not in (1, 2):
        raise ValueError(f"shading order {order}: the fit knows orders 1 and 2")
    if region is None:
        region = shading_region(depth > 0 if visible is None else visible, erode_px)
    total, unexplained, gram, moments, squares, count = shading_sums(
        np.ascontiguousarray(image, dtype=np.float64), np.ascontiguousarray(depth, np.float64),
        np.asarray(K, np.float64), np.ascontiguousarray(region), order)
    if count < min_pixels or total <= 1e-9:
        return 0.0
    # Any least-squares solution of the normal equations leaves this residual, so a
    # singular gram (a flat face: one normal) needs no special case.
    coef = np.linalg.lstsq(gram, moments, rcond=None)[0]
    residual = float(squares.sum() - (coef * moments).sum())
    return float(np.clip(1.0 - (max(residual, 0.0) + unexplained) / total, 0.0, 1.0))
