"""Branch D on a photo: the crop around the object's box (K updated), keypoints, descriptors
and the maps that the fits and searches score poses on."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np
import torch

from rgb2cad.geometry.crop import Box, crop_matrix, warp
from rgb2cad.geometry.edges import EdgeField, photo_edge_field
from rgb2cad.geometry.region import colour_bins
from rgb2cad.geometry.silhouette import CELL_SUPERSAMPLE
from rgb2cad.images import InputError
from rgb2cad.model.checkpoint import LoadedModel
from rgb2cad.model.encoding import encode_depth, encode_rgb
from rgb2cad.pipeline.estimate.config import EdgeConfig, EstimateConfig, LocateConfig
from rgb2cad.pipeline.estimate.locate import grabcut_box, keypoint_map_box


class EstimateError(InputError):
    """Input that cannot be estimated (an unreadable image, a box outside it, a repository of
    another model)."""


@dataclass
class PhotoFeatures:
    """Branch D keypoints of one photo, in the full image's pixel coordinates."""

    pixels: np.ndarray  # (Q, 2) (u, v)
    descriptors: np.ndarray  # (Q, D)
    scores: np.ndarray  # (Q,)
    global_descriptor: np.ndarray  # (C,)
    cell_px: float  # one cell's side in full-image pixels
    seconds: float
    prob_map: np.ndarray | None = None  # (h, w) keypoint probability of every cell
    K_crop: np.ndarray | None = None  # (3, 3) the network input's intrinsics
    input_size: int = 0  # the network input's side, px
    desc_map: np.ndarray | None = None  # (h, w, D) descriptors of every cell
    # What the scores of poses (scoring) read that does not depend on the pose, filled as
    # they need it, per object: the similarities of every cell to every keypoint with the
    # views' rotations (the descriptor fit's), the silhouette's arrays.
    score_cache: dict = field(default_factory=dict)
    _score_lock: threading.Lock = field(default_factory=threading.Lock, repr=False,
                                        compare=False)
    crop: np.ndarray | None = None  # (S, S, 3) uint8 the colour network input (none for depth)
    box: tuple | None = None  # (x0, y0, x1, y1) the object's box in the crop, px; None: none
    edge_canny: tuple[float, float] = EdgeConfig.canny  # Canny's, for edge_field
    mask_crop: np.ndarray | None = None  # (S, S) bool a detector's mask in the crop; None: none

    def cached(self, key, compute: Callable[[], object]):
        """score_cache[key], computed by compute() the first time. Searches in several threads
        ask at once; one computes while the others wait, instead of each computing it (the
        descriptor fit's similarities: 12 ms a photo and object)."""
        if key in self.score_cache:  # (a dict's look-up is atomic: no lock once it is there)
            return self.score_cache[key]
        with self._score_lock:
            if key not in self.score_cache:
                self.score_cache[key] = compute()
            return self.score_cache[key]

    @cached_property
    def edge_field(self) -> EdgeField | None:
        """The colour crop's edges (geometry.edges), computed when the edge search first asks;
        None for a depth map."""
        return None if self.crop is None else photo_edge_field(self.crop, *self.edge_canny)

    @property
    def fit_side(self) -> int:
        """The side, px, of the fits' silhouettes (scoring.fit_raster): CELL_SUPERSAMPLE
        samples across each cell of the keypoint map."""
        return self.prob_map.shape[0] * CELL_SUPERSAMPLE

    @cached_property
    def colour_bins(self) -> np.ndarray | None:
        """The colour crop's colour bins (geometry.region) at the resolution of the fits'
        silhouettes, for the region agreement; None for a depth map or without a map."""
        if self.crop is None or self.prob_map is None:
            return None
        side = self.fit_side
        return colour_bins(cv2.resize(self.crop, (side, side), interpolation=cv2.INTER_AREA))


def check_box(bbox: Box | None, width: int | None = None, height: int | None = None,
              image: str = "") -> None:
    """EstimateError unless the box (x0, y0, x1, y1) is four finite numbers, ordered (of
    some area), and overlaps the width x height image (where given; `image` names it)."""
    if bbox is None:
        return
    if len(bbox) != 4 or not np.isfinite(np.asarray(bbox, dtype=float)).all():
        raise EstimateError(f"box {tuple(bbox)}: needs four finite numbers x0,y0,x1,y1")
    x0, y0, x1, y1 = bbox
    if not (x1 > x0 and y1 > y0):
        raise EstimateError(f"box {tuple(bbox)}: needs x0 < x1 and y0 < y1 (a box of some "
                            "area, in pixels)")
    if width is None or height is None:
        return
    if x1 < 0 or y1 < 0 or x0 > width - 1 or y0 > height - 1:
        raise EstimateError(f"{image + ': ' if image else ''}box {tuple(bbox)} lies outside "
                            f"the {width}x{height} image")


def mask_coverage(mask: np.ndarray, crop_from_image: np.ndarray, size: int,
                  cells: int) -> np.ndarray:
    """(cells, cells) the share of each cell of the size px crop that a mask (H, W) bool of
    the image covers."""
    return cell_shares(warp(mask.astype(np.float32), crop_from_image, size, nearest=False),
                       cells)


def cell_shares(crop_mask: np.ndarray, cells: int) -> np.ndarray:
    """(cells, cells) the mean of a square (S, S) map over each cell of a cells x cells grid."""
    stride = crop_mask.shape[0] // cells
    return crop_mask.reshape(cells, stride, cells, stride).mean(axis=(1, 3))


def _masked(prob: torch.Tensor, coverage: np.ndarray, config: EstimateConfig
            ) -> tuple[torch.Tensor, np.ndarray]:
    """The keypoint scores (h, w) to choose keypoints by (off the mask grown by a cell: -1,
    never chosen, with MaskConfig.keypoints_inside) and the map the fits compare
    silhouettes against (MaskConfig.weight)."""
    weight = config.mask.weight
    network = prob.cpu().numpy()
    if config.mask.combine == "max":
        fit_map = np.maximum(weight * coverage, network).astype(np.float32)
    else:
        fit_map = (weight * coverage + (1 - weight) * network).astype(np.float32)
    if not config.mask.keypoints_inside:
        return prob, fit_map
    grown = cv2.dilate((coverage > 0).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    if not grown.any():
        return prob, fit_map
    inside = torch.as_tensor(grown, device=prob.device)
    return torch.where(inside, prob, torch.full_like(prob, -1.0)), fit_map


@torch.no_grad()
def photo_features(model: LoadedModel, image: np.ndarray, K: np.ndarray,
                   bbox: Box | None, config: EstimateConfig,
                   mask: np.ndarray | None = None) -> PhotoFeatures:
    """Keypoints of a photo (H, W, 3) uint8 through the photo branch, or of a depth map
    (H, W) float through the depth branch (the depth-to-depth upper bound), in the crop
    around bbox (or of the whole image); with the object's mask (H, W) bool from a detector,
    the fits' map and the keypoints follow it too (MaskConfig)."""
    start = time.perf_counter()
    h, w = image.shape[:2]
    check_box(bbox, w, h)
    if mask is not None and mask.shape != (h, w):
        raise EstimateError(f"the mask is {mask.shape[1]}x{mask.shape[0]} px, the image "
                            f"{w}x{h}: give the detector's mask of this image")
    crop_from_image = crop_matrix(w, h, bbox, config.size, config.margin)
    is_depth = image.ndim == 2
    crop = warp(image, crop_from_image, config.size, nearest=is_depth)
    net = model.depth_net if is_depth else model.photo_net
    device = next(net.parameters()).device
    if is_depth:
        K_crop = torch.as_tensor(crop_from_image @ K, dtype=torch.float32, device=device)
        x = encode_depth(torch.as_tensor(crop, dtype=torch.float32, device=device)[None],
                         K_crop[None])
    else:
        x = encode_rgb(torch.as_tensor(crop, device=device)[None])
    out = net(x)
    matching = config.matching
    prob_map = out["prob"][0]
    choose_by = prob_map
    mask_crop = None  # the mask in the crop, warped once for the fits and the shading
    if mask is not None and config.mask.weight > 0:
        mask_crop = warp(mask.astype(np.float32), crop_from_image, config.size, nearest=False)
        coverage = cell_shares(mask_crop, prob_map.shape[-1])
        choose_by, fit_map = _masked(prob_map, coverage, config)
        prob_map = torch.as_tensor(fit_map, device=prob_map.device)
    prob = out["prob"][0].flatten()
    chosen = choose_by.flatten()
    top = chosen.topk(min(matching.keypoints, int((chosen >= 0).sum()))).indices
    confident = top[prob[top] >= matching.min_score]
    if len(confident) >= 2 * matching.min_inliers:  # else keep the top ones regardless
        top = confident
    k = len(top)
    cells_w = out["prob"].shape[2]
    stride = config.size // cells_w
    rows, cols = (top // cells_w).cpu().numpy(), (top % cells_w).cpu().numpy()
    uv_crop = np.stack([cols * stride + stride // 2, rows * stride + stride // 2, np.ones(k)])
    uv = (np.linalg.inv(crop_from_image) @ uv_crop)[:2].T
    desc = out["desc"][0].flatten(1)[:, top].T.cpu().numpy()
    feats = out["features"][0].mean(dim=(1, 2))
    global_desc = torch.nn.functional.normalize(feats, dim=0).cpu().numpy()
    return PhotoFeatures(uv, desc, prob[top].cpu().numpy(), global_desc,
                         stride / crop_from_image[0, 0], time.perf_counter() - start,
                         prob_map.cpu().numpy(), crop_from_image @ K, config.size,
                         # (h, w, D) in memory order: the fits read it as (h * w, D).
                         out["desc"][0].permute(1, 2, 0).contiguous().cpu().numpy(),
                         crop=None if is_depth else crop, box=_box_in_crop(bbox, crop_from_image),
                         edge_canny=config.edges.canny,
                         mask_crop=None if mask_crop is None else mask_crop > 0.5)


def _box_in_crop(bbox: Box | None, crop_from_image: np.ndarray) -> Box | None:
    """The box (x0, y0, x1, y1) in the crop's pixels; None for None."""
    if bbox is None:
        return None
    x0, y0, x1, y1 = bbox
    corners = crop_from_image @ np.array([[x0, x1], [y0, y1], [1.0, 1.0]])
    return (float(corners[0, 0]), float(corners[1, 0]), float(corners[0, 1]),
            float(corners[1, 1]))


def locate_object(features: PhotoFeatures, image: np.ndarray, K: np.ndarray,
                  config: LocateConfig = LocateConfig()) -> Box | None:
    """The object's box (x0, y0, x1, y1) in a colour photo (H, W, 3) with intrinsics K (3, 3)
    from its features without a box: the keypoint map's largest blob, tightened by GrabCut;
    None where the map shows no keypoint."""
    crop_from_image = features.K_crop @ np.linalg.inv(K)
    coarse = keypoint_map_box(features.prob_map, crop_from_image, features.input_size)
    if coarse is None:
        return None
    return grabcut_box(image, coarse, config.grow, config.grabcut_iterations)
