"""How well a pose fits a photo: the model's silhouette against the keypoint map, the
descriptors at its projected keypoints, its edges against the photo's and its region
against the photo's colours. Each score is a pose (4, 4) cam_from_obj in the crop's camera
(PhotoFeatures.K_crop) to a number in [0, 1]."""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

from rgb2cad.cache.repository import ObjectRepository
from rgb2cad.geometry.crop import scale_crop_matrix
from rgb2cad.geometry.depth_raster import depth_map
from rgb2cad.geometry.edges import (
    MeshEdges,
    chance_agreement,
    edge_agreement,
    edge_evidence,
    edge_kernel_arguments,
)
from rgb2cad.geometry.pose_search import CompiledScore
from rgb2cad.geometry.region import band_spans, region_agreement
from rgb2cad.geometry.score_kernels import (
    descriptor_score,
    edge_pose_score,
    silhouette_scores,
)
from rgb2cad.geometry.search_kernels import (
    edge_pose_search,
    fit_pose_score,
    fit_pose_search,
)
from rgb2cad.geometry.shading import shading_agreement, shading_region
from rgb2cad.geometry.silhouette import cell_coverage, silhouette_raster, soft_iou
from rgb2cad.pipeline.estimate.config import EstimateConfig
from rgb2cad.pipeline.estimate.features import PhotoFeatures


def fit_raster(features: PhotoFeatures, repo: ObjectRepository,
               cam_from_obj: np.ndarray) -> np.ndarray:
    """(S, S) bool the model's silhouette at a pose, CELL_SUPERSAMPLE samples across each
    cell of the keypoint map (geometry.silhouette.silhouette_raster)."""
    return silhouette_raster(repo.outline_vertices, repo.outline_faces, features.K_crop,
                             cam_from_obj, features.input_size, features.fit_side,
                             repo.outline_winding)


def silhouette_arguments(features: PhotoFeatures, repo: ObjectRepository,
                         band_px: int) -> tuple:
    """The arguments of geometry.score_kernels.silhouette_scores after the pose, for the
    photo's keypoint map (which there must be) and colour bins (zeros for a depth map) and
    the repository's outline mesh (which must have faces), gathered once a photo and outline
    (features.score_cache)."""
    key = (repo.object_id, "silhouette", len(repo.outline_vertices), len(repo.outline_faces),
           band_px)

    def gathered() -> tuple:
        side = features.fit_side
        bins = features.colour_bins
        return (np.ascontiguousarray(repo.outline_vertices, np.float64),
                np.ascontiguousarray(repo.outline_faces, np.int64).reshape(-1, 3),
                -int(repo.outline_winding),
                scale_crop_matrix(0.0, 0.0, features.input_size, side) @ features.K_crop, side,
                np.ascontiguousarray(features.prob_map),
                np.zeros((side, side), np.int64) if bins is None
                else np.ascontiguousarray(bins, np.int64), band_px, band_spans(band_px), 16 ** 3)

    return features.cached(key, gathered)


def _compiled_silhouette(features: PhotoFeatures, repo: ObjectRepository,
                         cam_from_obj: np.ndarray, band_px: int | None) -> tuple[float, float]:
    """silhouette_scores at a pose, one compiled call that holds no lock: (soft IoU, region
    agreement of the rim band_px wide; 1 for None)."""
    return silhouette_scores(np.ascontiguousarray(cam_from_obj, dtype=np.float64),
                             *silhouette_arguments(features, repo, band_px or 0),
                             band_px is not None)


def silhouette_fit(features: PhotoFeatures, repo: ObjectRepository, cam_from_obj: np.ndarray,
                   raster: np.ndarray | None = None) -> float:
    """Soft IoU of the model's silhouette at a pose (or its fit_raster, where given) with the
    photo's keypoint map (cells); 1 where there is no map or no outline mesh. Without a
    raster, one compiled call (_compiled_silhouette)."""
    if features.prob_map is None or len(repo.outline_faces) == 0:
        return 1.0
    if raster is None:
        return _compiled_silhouette(features, repo, cam_from_obj, None)[0]
    return soft_iou(cell_coverage(raster, features.prob_map.shape[0]), features.prob_map)


def descriptor_arguments(features: PhotoFeatures, repo: ObjectRepository) -> tuple:
    """The arguments of geometry.score_kernels.descriptor_score after the pose, gathered once
    a photo and object (features.score_cache): the repository views' rotations, which have
    keypoints, the keypoints grouped by view (offsets (V + 1,) into xyz (N, 3)), the
    descriptors of the photo's cells (h * w, D) and of the keypoints (N, D), the similarity
    of each cell to each keypoint (h * w, N), NaN until a score asks for it, and the cells'
    camera; no views (descriptor fit 1) where there is no map."""
    return features.cached((repo.object_id, "descriptors"),
                           lambda: _descriptor_arrays(features, repo))


def _descriptor_arrays(features: PhotoFeatures, repo: ObjectRepository) -> tuple:
    """descriptor_arguments' arrays, gathered. The similarities are computed as the scores
    ask (edge_kernels.projected_similarity): all of them, one product of (h * w, D) and
    (D, N), took 7-22 ms of one core a photo and object, and the searches read some
    thousands of the 100,000."""
    views = len(repo.view_cam_from_obj) if features.desc_map is not None else 0
    if views == 0:
        empty = np.zeros((0, 0), np.float32)
        return (np.zeros((0, 3, 3)), np.zeros(0, bool), np.zeros(1, np.int64),
                np.zeros((0, 3)), empty, empty, np.zeros((0, 0)), np.eye(3), 1.0, 0, 0)
    h, w = features.desc_map.shape[:2]
    counts = np.bincount(repo.view, minlength=views)
    order = np.argsort(repo.view, kind="stable")  # each view's keypoints in file order
    return (np.ascontiguousarray(repo.view_cam_from_obj[:, :3, :3], dtype=np.float64),
            counts > 0, np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
            np.ascontiguousarray(repo.xyz[order], dtype=np.float64),
            np.ascontiguousarray(features.desc_map.reshape(h * w, -1), dtype=np.float32),
            np.ascontiguousarray(repo.descriptors[order], dtype=np.float32),
            np.full((h * w, len(order)), np.nan),
            np.ascontiguousarray(features.K_crop, dtype=np.float64),
            float(features.input_size / w), h, w)


def descriptor_fit(features: PhotoFeatures, repo: ObjectRepository,
                   cam_from_obj: np.ndarray) -> float:
    """How well the photo's descriptors agree with the model's at a pose: the keypoints of the
    repository view nearest the pose (of those with keypoints), projected into the photo's
    cells, against the descriptors there; the mean similarity (points off the grid count 0),
    at least 0. 1 where there is no map. One compiled call (score_kernels.descriptor_score)."""
    return descriptor_score(np.ascontiguousarray(cam_from_obj, dtype=np.float64),
                            *descriptor_arguments(features, repo))


def pose_fit(features: PhotoFeatures, repo: ObjectRepository, cam_from_obj: np.ndarray,
             raster: np.ndarray | None = None) -> float:
    """Verification's score of a pose: silhouette_fit x descriptor_fit, in [0, 1]."""
    return (silhouette_fit(features, repo, cam_from_obj, raster)
            * descriptor_fit(features, repo, cam_from_obj))


def fit_scorer(features: PhotoFeatures,
               repo: ObjectRepository) -> Callable[[np.ndarray], float]:
    """pose_fit of a pose, as a CompiledScore where the silhouette is drawn by the compiled
    loop (a keypoint map and an outline mesh), else through pose_fit."""
    if features.prob_map is None or len(repo.outline_faces) == 0:
        return lambda cam_from_obj: pose_fit(features, repo, cam_from_obj)
    return CompiledScore(fit_pose_score, fit_pose_search,
                         (silhouette_arguments(features, repo, 0),
                          descriptor_arguments(features, repo)))


def region_applies(features: PhotoFeatures, repo: ObjectRepository,
                   config: EstimateConfig) -> bool:
    """Whether the region agreement applies: a colour crop, a keypoint map and an outline."""
    return (config.region.power > 0 and features.colour_bins is not None
            and features.prob_map is not None and len(repo.outline_faces) > 0)


def region_fit(features: PhotoFeatures, repo: ObjectRepository, cam_from_obj: np.ndarray,
               config: EstimateConfig, raster: np.ndarray | None = None) -> float:
    """The region agreement (geometry.region) of the model's silhouette at a pose (or its
    fit_raster, where given) with the colour crop, ** RegionConfig.power; 1 where it does
    not apply. Without a raster, one compiled call (_compiled_silhouette)."""
    if not region_applies(features, repo, config):
        return 1.0
    band = config.region.band_px
    agreement = (_compiled_silhouette(features, repo, cam_from_obj, band)[1] if raster is None
                 else region_agreement(features.colour_bins, raster, band))
    return agreement ** config.region.power


def shading_applies(features: PhotoFeatures, repo: ObjectRepository,
                    config: EstimateConfig) -> bool:
    """Whether the shading agreement applies: ShadingConfig.power above 0, a colour crop, a
    detector's mask and an outline. Without a mask, occluders and the background inside a
    silhouette count as the object, and the shading lost 0.08 Acc_pi/6 on LM-O's annotated
    boxes."""
    return (config.shading.power > 0 and features.crop is not None
            and features.mask_crop is not None and len(repo.outline_faces) > 0)


def shading_fit(features: PhotoFeatures, repo: ObjectRepository, cam_from_obj: np.ndarray,
                config: EstimateConfig) -> float:
    """max(ShadingConfig.floor, shading agreement) ** power of a pose on the colour crop
    (geometry.shading), at ShadingConfig.side px (the model's depth drawn from repo's
    outline) on the detector's mask; 1 where it does not apply (shading_applies)."""
    settings = config.shading
    if not shading_applies(features, repo, config):
        return 1.0
    image, K, region = _shading_inputs(features, settings.side, settings.erode_px)
    depth = depth_map(repo.outline_vertices, repo.outline_faces, K, cam_from_obj,
                      settings.side, settings.side, repo.outline_winding)
    agreement = shading_agreement(image, depth, K, region=region, order=settings.order)
    return max(settings.floor, agreement) ** settings.power


def _shading_inputs(features: PhotoFeatures, side: int, erode_px: int) -> tuple:
    """The colour crop (side, side, 3) float64, its intrinsics (3, 3) and the pixels the
    shading compares (side, side) bool (the detector's mask eroded by erode_px,
    geometry.shading.shading_region), at `side` px (reduced by area), once a photo."""
    def gathered() -> tuple:
        image = cv2.resize(features.crop.astype(np.float32), (side, side),
                           interpolation=cv2.INTER_AREA).astype(np.float64)
        mask = cv2.resize(features.mask_crop.astype(np.float32), (side, side),
                          interpolation=cv2.INTER_AREA) > 0.5
        region = shading_region(mask, erode_px)
        return image, scale_crop_matrix(0.0, 0.0, features.crop.shape[0], side) @ \
            features.K_crop, region

    return features.cached(("shading", side, erode_px), gathered)


def _evidence_norm(features: PhotoFeatures) -> float:
    """What edge_evidence's log-likelihood ratio is divided by: any count that does not
    depend on the pose ranks alike; the box's half perimeter (2 px samples of its perimeter)
    keeps the ratio per point near -2..2."""
    x0, y0, x1, y1 = features.box or np.array([1, 1, 3, 3]) * features.input_size / 4
    return ((x1 - x0) + (y1 - y0)) or 1.0


def presence(features: PhotoFeatures, repo: ObjectRepository, edges: MeshEdges,
             cam_from_obj: np.ndarray, config: EstimateConfig) -> float | None:
    """How far the photo's evidence for the object at a pose rises above chance, in [0, 1]
    (0: none; docs/method.md, "Not found"): how far the silhouette splits the colours of its
    rim beyond chance, 2 x region_agreement - 1 with leave-one-out (0 for pure noise, which
    any silhouette splits when each pixel counts in its own histogram), floored at 0; times
    a penalty where the photo's edges are rarer at the model's than by chance (a blank or
    smooth photo): min(1, 2 x logistic(edge_evidence)) at the broad tolerance, 1 at or above
    chance. Both test the photo against its own chance level. None where they cannot be
    measured (a depth map, no keypoint map or no outline)."""
    if (features.edge_field is None or features.colour_bins is None
            or features.prob_map is None or len(repo.outline_faces) == 0):
        return None
    split = region_agreement(features.colour_bins, fit_raster(features, repo, cam_from_obj),
                             config.region.band_px, leave_one_out=True)
    tau_px = config.edges.tau_px[0]
    llr = edge_evidence(features.edge_field, edges, features.K_crop, cam_from_obj,
                        hidden_edge_depth(repo), tau_px,
                        chance_agreement(features.edge_field, tau_px),
                        _evidence_norm(features), *config.edges.show)
    edges_factor = min(1.0, 1.0 + float(np.tanh(0.5 * llr)))  # 2 x logistic, -inf gives 0
    return max(0.0, 2.0 * split - 1.0) * edges_factor


def hidden_edge_depth(repo: ObjectRepository) -> float:
    """How far behind the surface seen an edge point counts as hidden, CAD units."""
    return 0.03 * repo.size


def edge_scorer(features: PhotoFeatures, repo: ObjectRepository, edges: MeshEdges,
                config: EstimateConfig, tau_px: float):
    """The edge search's score of a pose (4, 4) -> float in [0, 1]: the agreement of the
    model's `edges` with the photo's (EdgeConfig.score) at tolerance tau_px, times
    pose_fit ** EdgeConfig.fit_power, times region_fit on a colour photo."""
    drawn = features.prob_map is not None and len(repo.outline_faces) > 0
    if config.edges.score != "mean" and drawn and region_applies(features, repo, config):
        return _compiled_edge_scorer(features, repo, edges, config, tau_px)
    tolerance = hidden_edge_depth(repo)
    if config.edges.score == "mean":
        def agreement(pose):
            return edge_agreement(features.edge_field, edges, features.K_crop, pose,
                                  tolerance, tau_px)
    else:
        chance = chance_agreement(features.edge_field, tau_px)
        norm = _evidence_norm(features)

        def agreement(pose):
            llr = edge_evidence(features.edge_field, edges, features.K_crop, pose,
                                tolerance, tau_px, chance, norm, *config.edges.show)
            return 0.5 * (1.0 + np.tanh(0.5 * llr))  # the logistic, without overflow
    power = config.edges.fit_power

    def score(pose):
        # One silhouette serves the fit's cells and the region's rim.
        raster = fit_raster(features, repo, pose) if drawn else None
        return (agreement(pose) * pose_fit(features, repo, pose, raster) ** power
                * region_fit(features, repo, pose, config, raster))

    return score


def _compiled_edge_scorer(features: PhotoFeatures, repo: ObjectRepository, edges: MeshEdges,
                          config: EstimateConfig, tau_px: float):
    """edge_scorer's evidence score as one compiled call a pose
    (geometry.score_kernels.edge_pose_score, the descriptor fit included), the arrays it
    reads gathered once."""
    field = features.edge_field
    fixed = (
        *silhouette_arguments(features, repo, config.region.band_px),
        # The edge field's side, as edge_evidence's.
        *edge_kernel_arguments(edges, features.K_crop, field.distance.shape[0]),
        float(hidden_edge_depth(repo)),
        field.closeness(float(tau_px)), np.ascontiguousarray(field.gradient),
        np.ascontiguousarray(chance_agreement(field, tau_px)),
        float(config.edges.show[0]), float(config.edges.show[1]),
        float(_evidence_norm(features)), *descriptor_arguments(features, repo),
        float(config.edges.fit_power), float(config.region.power))

    return CompiledScore(edge_pose_score, edge_pose_search, fixed)
