"""`rgb2cad estimate`: object pose in photos from a descriptor repository (no Blender).

Branch D keypoints on the photo (its box, cropped and resized with K updated), matched to the
repository, RANSAC + PnP in the full image's camera.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import cv2
import numpy as np
import torch

from rgb2cad.cache.repository import ObjectRepository
from rgb2cad.geometry.camera import project
from rgb2cad.geometry.edge_templates import match_templates, template_pose
from rgb2cad.geometry.edges import (
    EdgeField,
    MeshEdges,
    align_edges,
    chance_agreement,
    edge_agreement,
    edge_evidence,
    photo_edge_field,
)
from rgb2cad.geometry.pnp import solve_pnp_ransac
from rgb2cad.geometry.pose_search import local_search, place_on_mask
from rgb2cad.geometry.region import colour_bins, region_agreement
from rgb2cad.geometry.silhouette import cell_coverage, silhouette_raster, soft_iou
from rgb2cad.geometry.viewpoint import angles_from_rotation, geodesic_distances
from rgb2cad.model.augment import scale_crop_matrix, warp
from rgb2cad.model.checkpoint import LoadedModel
from rgb2cad.model.encoding import encode_depth, encode_rgb
from rgb2cad.pipeline.locate import grabcut_box, keypoint_map_box
from rgb2cad.pipeline.matching import match_descriptors, voted_views

log = logging.getLogger(__name__)

FIT_SUPERSAMPLE = 8  # silhouette samples across a cell of the keypoint map, each way


@dataclass(frozen=True)
class EstimateConfig:
    size: int = 256  # network input side: 16 x 16 = 256 cells, at least the 200 keypoints
    margin: float = 2.0  # crop side = margin x the box's longer side
    keypoints: int = 200  # top-scoring cells of the photo
    min_score: float = 0.5  # ...among those the KPN calls keypoints (probability >= 0.5)
    ratio: float = 1.0  # 3D-aware ratio test of matching; 1 switches it off
    vote_views: int = 2  # match only to the keypoints of the most voted repository views
    threshold_cells: float = 2.0  # RANSAC reprojection threshold, in cells of the crop
    iterations: int = 2000
    min_inliers: int = 6
    pnp_candidates: int = 5  # objects of a catalogue, best matching first, that get a PnP
    refine: bool = True
    # Besides the PnP on the voted views' matches, one PnP on each of this many most voted
    # views alone (for the pnp_candidates only); with verify, the hypothesis that best fits
    # the photo (model silhouette against the keypoint map, times descriptor agreement) wins.
    view_hypotheses: int = 8
    verify: bool = True
    # RANSAC iterations of each view hypothesis: where a view's matches hold no consensus
    # (another object, a wrong view) USAC runs them all, so fewer keep 9 PnPs cheap.
    hypothesis_iterations: int = 300
    # With verify, a search for the best-fitting pose (beyond the paper): the repository
    # views' rotations, placed on the keypoint map, join the PnP hypotheses, and the
    # search_candidates best-fitting ones are refined by a local search of the fit
    # (search_evaluations fits each; 0 switches the search, placements included, off).
    search_candidates: int = 3
    search_evaluations: int = 150
    # Fits use the outline mesh coarsened (vertex clustering) to at most this many faces: a
    # silhouette on the 16 x 16 grid needs no more, and a search fits a pose some 500 times.
    fit_faces: int = 2000
    # With the search on a colour photo, an edge search (beyond the paper): the edge_candidates
    # best-fitting distinct candidates are searched again for fit x edge agreement (the
    # model's visible contour and crease edges on the photo's edges, geometry.edges):
    # edge_evaluations each with a broad edge tolerance, then the edge_keep best
    # edge_refine_evaluations more with a sharp one. 0 candidates switches it off.
    edge_candidates: int = 6
    edge_evaluations: int = 20
    edge_keep: int = 3
    edge_refine_evaluations: int = 80  # 40 left the sharp, region-weighted score unconverged
    edge_tau_px: tuple[float, float] = (4.0, 2.0)  # tolerance of the broad and sharp stages
    # Edges come from the outline mesh coarsened to at most this many faces (their
    # visibility from the fit_faces one): a 30k-face scan costs 25 ms a score, 5k about 4.
    edge_faces: int = 5000
    # Each candidate starts the edge search aligned by this many iterations of edge ICP
    # (geometry.edges.align_edges), which moves all six degrees of freedom at once.
    edge_icp: int = 8
    # The edge search's score is the edges' score x pose_fit ** edge_fit_power: the fit's
    # keypoint map and descriptors are coarse on thin objects, where at 1 they outvoted the
    # edges (the demo's wrench: a fit of 0.1 at the true pose against 0.5 at a wrong one),
    # and a weakly trained network's fit misleads more (0.25 against 0.5: 0.81 against 0.73
    # on such a demo model, the same or better on four others).
    edge_fit_power: float = 0.25
    # The edge search's agreement: "evidence" (geometry.edges.edge_evidence), the
    # log-likelihood ratio of the photo's edges at the model's against chance, over the
    # object box's perimeter, through a logistic; "mean", the mean agreement over the
    # model's visible edge points, which favours a pose that hides weakly showing creases
    # (a bed seen from below, a mug's handle behind it). edge_show is the share of contour
    # and of crease points assumed to show in a photo.
    edge_score: str = "evidence"
    edge_show: tuple[float, float] = (0.9, 0.5)
    # Canny's thresholds for the photo's edges: low enough for faint creases, which the
    # evidence weighs against how often edges lie near by chance (30 / 90, the earlier
    # ones, missed the shading across many creases).
    edge_canny: tuple[float, float] = (15.0, 45.0)
    # The edge search's score is also times region ** region_power, the region agreement of
    # the model's silhouette with the photo's colours (geometry.region): edges weigh the
    # outline's shape, the region whether object or background lies inside it. 0 switches
    # it off; region_band_px is the width of the rim it compares.
    region_power: float = 2.0
    region_band_px: int = 3  # at the fits' silhouette resolution, 128 px for a 256 px crop
    # The edge search's starts chosen by their fit times the region agreement
    # ** region_power, not by the fit alone.
    pool_region: bool = True
    # The edge templates' best matches ranked by their edge score times the region
    # agreement ** region_power before the distinct template_candidates are kept: the
    # templates' edges alone rank a half-turned thin tool alike.
    template_region: bool = True
    # With the edge search, edge templates (beyond the paper, geometry.edge_templates): the
    # model's edges from template_views directions over the sphere, each at template_rolls
    # turns, fitted to the photo's object box and scored on its edges; the
    # template_candidates best join the edge search's candidates. They need the box;
    # 0 candidates switches them off.
    template_candidates: int = 8
    template_views: int = 400
    template_rolls: int = 72
    template_points: int = 96
    # A colour photo without a box: locate the object first (pipeline.locate), from the
    # keypoint map of the whole photo tightened by GrabCut, and crop around that box. On the
    # demo's 108 views it raised Acc_pi/6 from 0.46 (the whole image) to 0.57; their true
    # boxes give 0.80.
    locate: bool = True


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
    # (object id, view) -> (h * w, N_v) similarities of every cell to the view's keypoints,
    # filled by descriptor_fit as it needs them (a pose search asks for a few views often).
    view_similarity: dict = field(default_factory=dict)
    crop: np.ndarray | None = None  # (S, S, 3) uint8 the colour network input (none for depth)
    box: tuple | None = None  # (x0, y0, x1, y1) the object's box in the crop, px; None: none
    edge_canny: tuple[float, float] = EstimateConfig.edge_canny  # Canny's, for edge_field

    @cached_property
    def edge_field(self) -> EdgeField | None:
        """The colour crop's edges (geometry.edges), computed when the edge search first asks;
        None for a depth map."""
        return None if self.crop is None else photo_edge_field(self.crop, *self.edge_canny)

    @property
    def fit_side(self) -> int:
        """The side, px, of the fits' silhouettes (fit_raster): FIT_SUPERSAMPLE samples across
        each cell of the keypoint map."""
        return self.prob_map.shape[0] * FIT_SUPERSAMPLE

    @cached_property
    def colour_bins(self) -> np.ndarray | None:
        """The colour crop's colour bins (geometry.region) at the resolution of the fits'
        silhouettes (fit_raster), for the region agreement; None for a depth map or without
        a keypoint map."""
        if self.crop is None or self.prob_map is None:
            return None
        side = self.fit_side
        return colour_bins(cv2.resize(self.crop, (side, side), interpolation=cv2.INTER_AREA))


class EstimateError(ValueError):
    """Input that cannot be estimated (an unreadable image, a box outside it)."""


def read_image(path: Path) -> np.ndarray:
    """RGB (H, W, 3) uint8 of an image file; EstimateError naming the file if unreadable."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise EstimateError(f"{path}: unreadable image; check the file is a PNG or JPEG")
    return bgr[..., ::-1].copy()


def crop_matrix(width: int, height: int, bbox: tuple[float, float, float, float] | None,
                config: EstimateConfig) -> np.ndarray:
    """crop_from_image (3, 3): the square around the box (margin x its longer side), or the
    whole image, onto the network input. Raises EstimateError for a box outside the image."""
    if bbox is None:
        cx, cy, side = (width - 1) / 2, (height - 1) / 2, float(max(width, height))
    else:
        x0, y0, x1, y1 = bbox
        if not (x1 > x0 and y1 > y0):
            raise EstimateError(f"box {bbox}: needs x0 < x1 and y0 < y1")
        if x1 < 0 or y1 < 0 or x0 > width - 1 or y0 > height - 1:
            raise EstimateError(f"box {bbox} lies outside the {width}x{height} image")
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        side = config.margin * max(x1 - x0, y1 - y0)
    return scale_crop_matrix(cx - side / 2 + 0.5, cy - side / 2 + 0.5, side, config.size)


@torch.no_grad()
def photo_features(model: LoadedModel, image: np.ndarray, K: np.ndarray,
                   bbox: tuple | None, config: EstimateConfig) -> PhotoFeatures:
    """Keypoints of a photo (H, W, 3) uint8 through the photo branch, or of a depth map
    (H, W) float through the depth branch (the depth-to-depth upper bound)."""
    start = time.perf_counter()
    h, w = image.shape[:2]
    crop_from_image = crop_matrix(w, h, bbox, config)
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
    prob = out["prob"][0].flatten()
    top = prob.topk(min(config.keypoints, prob.numel())).indices
    confident = top[prob[top] >= config.min_score]
    if len(confident) >= 2 * config.min_inliers:  # else keep the top ones regardless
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
                         out["prob"][0].cpu().numpy(), crop_from_image @ K, config.size,
                         out["desc"][0].permute(1, 2, 0).cpu().numpy(),
                         crop=None if is_depth else crop, box=_box_in_crop(bbox, crop_from_image),
                         edge_canny=config.edge_canny)


def _box_in_crop(bbox: tuple | None, crop_from_image: np.ndarray) -> tuple | None:
    """The box (x0, y0, x1, y1) in the crop's pixels; None for None."""
    if bbox is None:
        return None
    x0, y0, x1, y1 = bbox
    corners = crop_from_image @ np.array([[x0, x1], [y0, y1], [1.0, 1.0]])
    return (float(corners[0, 0]), float(corners[1, 0]), float(corners[0, 1]),
            float(corners[1, 1]))


def locate_object(features: PhotoFeatures, image: np.ndarray, K: np.ndarray) -> tuple | None:
    """The object's box (x0, y0, x1, y1) in a colour photo (H, W, 3) with intrinsics K (3, 3)
    from its features without a box: the keypoint map's largest blob, tightened by GrabCut;
    None where the map shows no keypoint."""
    crop_from_image = features.K_crop @ np.linalg.inv(K)
    coarse = keypoint_map_box(features.prob_map, crop_from_image, features.input_size)
    return None if coarse is None else grabcut_box(image, coarse)


def match_object(features: PhotoFeatures, repo: ObjectRepository,
                 config: EstimateConfig) -> dict:
    """Matches of a photo's keypoints to one object's repository, with a score (the sum of
    their similarities) that ranks objects of a catalogue before any PnP; "views" are the
    repository views, most voted first, for the view hypotheses."""
    t0 = time.perf_counter()
    sim_all = features.descriptors @ repo.descriptors.T
    views = voted_views(sim_all, repo.view) if sim_all.size else np.zeros(0, int)
    q, r, sim = match_descriptors(features.descriptors, repo.descriptors, repo.xyz, repo.size,
                                  config.ratio, repo_view=repo.view,
                                  vote_views=config.vote_views, sim=sim_all, view_order=views)
    return {"repo": repo, "q": q, "r": r, "score": float(sim.sum()), "views": views,
            "seconds_matching": time.perf_counter() - t0}


def view_hypotheses(features: PhotoFeatures, matched: dict,
                    config: EstimateConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """(query, repository) index arrays of the matches to each of the view_hypotheses most
    voted repository views alone (`matched` from match_object)."""
    repo = matched["repo"]
    if config.view_hypotheses <= 0 or len(features.descriptors) == 0:
        return []
    hypotheses = []
    for v in matched["views"][:config.view_hypotheses]:
        sel = np.flatnonzero(repo.view == v)
        q, r, _ = match_descriptors(features.descriptors, repo.descriptors[sel], repo.xyz[sel],
                                    repo.size, config.ratio)
        hypotheses.append((q, sel[r]))
    return hypotheses


def fit_raster(features: PhotoFeatures, repo: ObjectRepository,
               cam_from_obj: np.ndarray) -> np.ndarray:
    """(S, S) bool the model's silhouette at a pose, FIT_SUPERSAMPLE samples across each
    cell of the keypoint map (geometry.silhouette.silhouette_raster)."""
    return silhouette_raster(repo.outline_vertices, repo.outline_faces, features.K_crop,
                             cam_from_obj, features.input_size, features.fit_side)


def silhouette_fit(features: PhotoFeatures, repo: ObjectRepository, cam_from_obj: np.ndarray,
                   raster: np.ndarray | None = None) -> float:
    """Soft IoU of the model's silhouette at a pose (or its fit_raster, where given) with the
    photo's keypoint map (cells); 1 where there is no map or no outline mesh."""
    if features.prob_map is None or len(repo.outline_faces) == 0:
        return 1.0
    if raster is None:
        raster = fit_raster(features, repo, cam_from_obj)
    return soft_iou(cell_coverage(raster, features.prob_map.shape[0]), features.prob_map)


def descriptor_fit(features: PhotoFeatures, repo: ObjectRepository,
                   cam_from_obj: np.ndarray) -> float:
    """How well the photo's descriptors agree with the model's at a pose: the keypoints of the
    repository view nearest the pose (of those with keypoints), projected into the photo's
    cells, against the descriptors there; the mean similarity (points off the grid count 0),
    at least 0. 1 where there is no map."""
    if features.desc_map is None or len(repo.view_cam_from_obj) == 0:
        return 1.0
    # The nearest view with keypoints: a thin part seen end-on may leave a view none, and
    # a pose near it would score 0 however well it fits.
    described = np.bincount(repo.view, minlength=len(repo.view_cam_from_obj)) > 0
    if not described.any():
        return 0.0
    distance = geodesic_distances(cam_from_obj[:3, :3], repo.view_cam_from_obj[:, :3, :3])
    nearest = int(np.argmin(np.where(described, distance, np.inf)))
    sel = np.flatnonzero(repo.view == nearest)
    h, w = features.desc_map.shape[:2]
    key = (repo.object_id, nearest)
    if key not in features.view_similarity:
        features.view_similarity[key] = (features.desc_map.reshape(h * w, -1)
                                         @ repo.descriptors[sel].T)
    similarity = features.view_similarity[key]
    points = repo.xyz[sel] @ cam_from_obj[:3, :3].T + cam_from_obj[:3, 3]
    stride = features.input_size / w
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = points @ features.K_crop.T
        cells = np.floor(uv[:, :2] / uv[:, 2:] / stride)
    ok = (points[:, 2] > 0) & np.isfinite(cells).all(axis=1)
    ok &= (cells[:, 0] >= 0) & (cells[:, 0] < w) & (cells[:, 1] >= 0) & (cells[:, 1] < h)
    cols, rows = cells[ok].astype(int).T
    sims = similarity[rows * w + cols, np.flatnonzero(ok)]
    return max(0.0, float(sims.sum()) / len(sel))


def pose_fit(features: PhotoFeatures, repo: ObjectRepository, cam_from_obj: np.ndarray,
             raster: np.ndarray | None = None) -> float:
    """Verification's score of a pose: silhouette_fit x descriptor_fit, in [0, 1]."""
    return (silhouette_fit(features, repo, cam_from_obj, raster)
            * descriptor_fit(features, repo, cam_from_obj))


def placed_view_poses(features: PhotoFeatures, repo: ObjectRepository,
                      centre: np.ndarray) -> list[np.ndarray]:
    """The rotation of every repository view, placed with the object point `centre` (3,) on
    the photo's keypoint map (pose_search.place_on_mask): pose candidates that need no
    matches."""
    poses = []
    for view in repo.view_cam_from_obj:
        pose = place_on_mask(repo.outline_vertices, repo.outline_faces, view[:3, :3], centre,
                             features.K_crop, features.input_size, features.prob_map,
                             10.0 * repo.size)
        if pose is not None:
            poses.append(pose)
    return poses


def template_candidates(features: PhotoFeatures, repo: ObjectRepository,
                        fit_repo: ObjectRepository, config: EstimateConfig) -> list:
    """The template_candidates best distinct edge templates on the photo (EstimateConfig) as
    candidates, best first, their fit the template's score (with template_region, times
    region_fit on fit_repo, the repository with its outline coarsened for fits); none
    without a box or an edge field."""
    if config.template_candidates <= 0 or features.box is None or features.edge_field is None:
        return []
    templates = repo.edge_templates(config.edge_faces, config.fit_faces, config.template_views,
                                    config.template_points)
    # Neighbouring views match alike: take more, and keep the distinct ones.
    found = match_templates(features.edge_field, templates, features.K_crop, features.box,
                            config.template_rolls, config.edge_tau_px[0],
                            4 * config.template_candidates)
    found = [_Candidate(template_pose(templates, m, features.K_crop), m.score) for m in found]
    if config.template_region:
        for c in found:
            c.fit *= region_fit(features, fit_repo, c.cam_from_obj, config)
        found.sort(key=lambda c: c.fit, reverse=True)
    return distinct_candidates(found, config.template_candidates)


def _region_on(features: PhotoFeatures, repo: ObjectRepository, config: EstimateConfig) -> bool:
    """Whether the region agreement applies: a colour crop, a keypoint map and an outline."""
    return (config.region_power > 0 and features.colour_bins is not None
            and features.prob_map is not None and len(repo.outline_faces) > 0)


def region_fit(features: PhotoFeatures, repo: ObjectRepository, cam_from_obj: np.ndarray,
               config: EstimateConfig, raster: np.ndarray | None = None) -> float:
    """The region agreement (geometry.region) of the model's silhouette at a pose (or its
    fit_raster, where given) with the colour crop, ** region_power; 1 where it does not
    apply."""
    if not _region_on(features, repo, config):
        return 1.0
    if raster is None:
        raster = fit_raster(features, repo, cam_from_obj)
    return region_agreement(features.colour_bins, raster, config.region_band_px) \
        ** config.region_power


def _hidden_edge_depth(repo: ObjectRepository) -> float:
    """How far behind the surface seen an edge point counts as hidden, CAD units."""
    return 0.03 * repo.size


def edge_scorer(features: PhotoFeatures, repo: ObjectRepository, edges: MeshEdges,
                config: EstimateConfig, tau_px: float):
    """The edge search's score of a pose (4, 4) -> float in [0, 1]: the agreement of the
    model's `edges` with the photo's (EstimateConfig.edge_score) at tolerance tau_px, times
    pose_fit ** edge_fit_power, times the region agreement ** region_power on a colour
    photo."""
    tolerance = _hidden_edge_depth(repo)
    if config.edge_score == "mean":
        def agreement(pose):
            return edge_agreement(features.edge_field, edges, features.K_crop, pose,
                                  tolerance, tau_px)
    else:
        chance = chance_agreement(features.edge_field, tau_px)
        # Any count that does not depend on the pose ranks alike; the box's perimeter in
        # 2 px samples keeps the ratio per point near -2..2 for the logistic.
        x0, y0, x1, y1 = features.box or np.array([1, 1, 3, 3]) * features.input_size / 4
        norm = ((x1 - x0) + (y1 - y0)) or 1.0

        def agreement(pose):
            llr = edge_evidence(features.edge_field, edges, features.K_crop, pose,
                                tolerance, tau_px, chance, norm, *config.edge_show)
            return 0.5 * (1.0 + np.tanh(0.5 * llr))  # the logistic, without overflow
    power = config.edge_fit_power
    drawn = features.prob_map is not None and len(repo.outline_faces) > 0

    def score(pose):
        # One silhouette serves the fit's cells and the region's rim.
        raster = fit_raster(features, repo, pose) if drawn else None
        return (agreement(pose) * pose_fit(features, repo, pose, raster) ** power
                * region_fit(features, repo, pose, config, raster))

    return score


def edge_search(features: PhotoFeatures, repo: ObjectRepository, edges: MeshEdges,
                candidates: list, centre: np.ndarray, config: EstimateConfig,
                templated: list = ()) -> list:
    """The edge stage of the pose search (EstimateConfig.edge_candidates): candidates (best
    first) and the `templated` candidates searched again for edge_scorer's score (the
    agreement with the model's `edges`, the fit and the region agreement); returns the
    refined ones, their fit the sharp stage's score."""
    tolerance = _hidden_edge_depth(repo)
    broad = edge_scorer(features, repo, edges, config, config.edge_tau_px[0])
    sharp = edge_scorer(features, repo, edges, config, config.edge_tau_px[1])
    if config.pool_region:
        candidates = sorted(candidates, reverse=True, key=lambda c: c.fit * region_fit(
            features, repo, c.cam_from_obj, config))
    pool = distinct_candidates(candidates, config.edge_candidates)
    pool = distinct_candidates(pool + list(templated), len(pool) + len(templated))
    starts = [c.cam_from_obj for c in pool]
    if config.edge_icp > 0:
        starts = [align_edges(features.edge_field, edges, features.K_crop, p, tolerance,
                              config.edge_icp) for p in starts]
    found = [local_search(broad, p, centre, config.edge_evaluations)[:2] for p in starts]
    found.sort(key=lambda pose_score: pose_score[1], reverse=True)
    refined = []
    for pose, _ in found[:config.edge_keep]:
        pose, score, _ = local_search(sharp, pose, centre, config.edge_refine_evaluations,
                                      angle=np.radians(5.0), shift=0.01)
        refined.append(_Candidate(pose, score))
    return refined


@dataclass
class _Candidate:
    cam_from_obj: np.ndarray  # (4, 4)
    fit: float
    q: np.ndarray | None = None  # (M,) the PnP's query indices; None for searched poses
    inliers: np.ndarray | None = None  # (I,) indices into q


def _reprojection_inliers(features: PhotoFeatures, repo: ObjectRepository,
                          hypotheses: list[tuple[np.ndarray, np.ndarray]], K: np.ndarray,
                          cam_from_obj: np.ndarray, config: EstimateConfig):
    """The distinct matches of all hypotheses, and which of them (indices) a pose reprojects
    within the RANSAC threshold."""
    pairs = np.unique(np.concatenate([np.stack([q, r], axis=1) for q, r in hypotheses]
                                     + [np.zeros((0, 2), int)]).astype(int), axis=0)
    q, r = pairs[:, 0], pairs[:, 1]
    if len(pairs) == 0:
        return q, np.zeros(0, int)
    error = np.linalg.norm(project(K, cam_from_obj, repo.xyz[r]) - features.pixels[q], axis=1)
    return q, np.flatnonzero(error < config.threshold_cells * features.cell_px)


def distinct_candidates(candidates: list, count: int, min_angle: float = np.radians(10.0),
                        min_shift: float = 0.05) -> list:
    """The first `count` of candidates (best first) that differ from every one kept before by
    at least min_angle of rotation or min_shift x depth of translation."""
    kept = []
    for c in candidates:
        if len(kept) == count:
            break
        pose = c.cam_from_obj
        near = [k for k in kept
                if geodesic_distances(pose[:3, :3], k.cam_from_obj[None, :3, :3])[0] < min_angle
                and np.linalg.norm(pose[:3, 3] - k.cam_from_obj[:3, 3])
                < min_shift * abs(pose[2, 3])]
        if not near:
            kept.append(c)
    return kept


def solve_hypotheses(features: PhotoFeatures, repo: ObjectRepository,
                     hypotheses: list[tuple[np.ndarray, np.ndarray]], K: np.ndarray,
                     config: EstimateConfig) -> dict:
    """RANSAC + PnP on each (query, repository) hypothesis (the first with `iterations`, the
    others with `hypothesis_iterations`); with verify, the pose search (EstimateConfig) adds
    its candidates, and on a colour photo the edge search (edge_search, with the edge
    templates' candidates) replaces them by its refined ones. The winner (with verify the
    best fit: pose_fit, or the edge search's score after it; else the most inliers; ties go
    to the most inliers) as a dict with
    ok, cam_from_obj, inliers, matches, fit, score, reason, inlier_pixels. A searched pose's
    inliers are those of all hypotheses' matches that it reprojects within the RANSAC
    threshold."""
    full_outline = repo
    if len(repo.outline_faces) > config.fit_faces:
        vertices, faces = repo.coarse_outline(config.fit_faces)
        repo = dataclasses.replace(repo, outline_vertices=vertices, outline_faces=faces)
    candidates, reasons = [], []
    for k, (q, r) in enumerate(hypotheses):
        iterations = config.iterations if k == 0 else config.hypothesis_iterations
        result = solve_pnp_ransac(repo.xyz[r], features.pixels[q], K,
                                  config.threshold_cells * features.cell_px, iterations,
                                  config.min_inliers, config.refine)
        if not result.ok:
            reasons.append(result.reason)
            continue
        fit = pose_fit(features, repo, result.cam_from_obj) if config.verify else 1.0
        candidates.append(_Candidate(result.cam_from_obj, fit, q, result.inliers))
    searching = (config.verify and config.search_candidates > 0
                 and features.prob_map is not None and len(repo.outline_faces) > 0)
    centre = repo.outline_centre()
    if searching:
        candidates += [_Candidate(p, pose_fit(features, repo, p))
                       for p in placed_view_poses(features, repo, centre)]

    def key(c: _Candidate):
        count = -1 if c.inliers is None else len(c.inliers)
        return (c.fit, count) if config.verify else (count,)

    if searching:
        candidates.sort(key=key, reverse=True)
        for start in candidates[:config.search_candidates]:
            pose, fit, _ = local_search(lambda p: pose_fit(features, repo, p),
                                        start.cam_from_obj, centre, config.search_evaluations)
            candidates.append(_Candidate(pose, fit))
    if searching and config.edge_candidates > 0 and features.edge_field is not None:
        candidates.sort(key=key, reverse=True)
        edges = full_outline.outline_edges(config.edge_faces, config.fit_faces)
        templated = template_candidates(features, full_outline, repo, config)
        candidates = edge_search(features, repo, edges, candidates, centre, config, templated)
    if not candidates:
        return {"object_id": repo.object_id, "ok": False, "cam_from_obj": np.eye(4),
                "inliers": 0, "matches": int(len(hypotheses[0][0])) if hypotheses else 0,
                "fit": 0.0 if config.verify else 1.0, "score": 0.0,
                "reason": reasons[0] if reasons else "no match hypotheses",
                "inlier_pixels": np.zeros((0, 2))}
    best = max(candidates, key=key)
    if best.q is None:
        best.q, best.inliers = _reprojection_inliers(features, repo, hypotheses, K,
                                                     best.cam_from_obj, config)
    return {"object_id": repo.object_id, "ok": True, "cam_from_obj": best.cam_from_obj,
            "inliers": int(len(best.inliers)), "matches": int(len(best.q)),
            "fit": float(best.fit),
            "score": float(best.fit if config.verify else len(best.inliers)), "reason": "",
            "inlier_pixels": features.pixels[best.q][best.inliers]}


def solve_object(features: PhotoFeatures, matched: dict, K: np.ndarray,
                 config: EstimateConfig) -> dict:
    """Pose of one object: its voted views' matches and its view hypotheses solved and
    verified (solve_hypotheses), with the stage timings."""
    t0 = time.perf_counter()
    repo = matched["repo"]
    hypotheses = [(matched["q"], matched["r"]), *view_hypotheses(features, matched, config)]
    t1 = time.perf_counter()
    out = solve_hypotheses(features, repo, hypotheses, K, config)
    out["seconds_matching"] = matched["seconds_matching"] + t1 - t0
    out["seconds_pnp"] = time.perf_counter() - t1
    return out


def estimate_image(model: LoadedModel, image: np.ndarray, K: np.ndarray,
                   repos: dict[str, ObjectRepository], bbox: tuple | None = None,
                   config: EstimateConfig = EstimateConfig()) -> dict:
    """Pose of the best-matching object (most inliers) of `repos` in one photo (H, W, 3)
    (or depth map (H, W), see photo_features). Without a bbox a colour photo's object is
    located first (EstimateConfig.locate).

    Returns a JSON-ready dict: object_id, R (3x3 rows), t, azimuth, elevation, inplane
    (radians, docs/conventions.md), inliers, matches, fit (the verification's agreement,
    0..1; 1 without verify), ok (and reason), runner_up, timings, and located_bbox (the
    located box, where one was located).
    """
    features = photo_features(model, image, K, bbox, config)
    located = None
    if bbox is None and config.locate and image.ndim == 3:
        located = locate_object(features, image, K)
        if located is not None:
            seconds = features.seconds
            features = photo_features(model, image, K, located, config)
            features.seconds += seconds
    matched = [match_object(features, repo, config) for repo in repos.values()]
    matched.sort(key=lambda m: m["score"], reverse=True)
    # PnP for the best-matching few only: a catalogue of 100 costs 100 matchings, not 100 PnPs.
    results = [solve_object(features, m, K, config) for m in matched[:config.pnp_candidates]]
    results.sort(key=lambda r: (r["ok"], r["score"]), reverse=True)
    best = results[0]
    pose = best["cam_from_obj"]
    az, el, inplane = angles_from_rotation(pose[:3, :3], repos[best["object_id"]].up_axis)
    record = {
        "object_id": best["object_id"], "ok": best["ok"],
        "R": pose[:3, :3].tolist(), "t": pose[:3, 3].tolist(),
        "azimuth": az, "elevation": el, "inplane": inplane,
        "inliers": best["inliers"], "matches": best["matches"], "fit": best["fit"],
        "seconds": {"network": features.seconds,
                    "matching": sum(m["seconds_matching"] for m in matched),
                    "pnp": sum(r["seconds_pnp"] for r in results)},
    }
    if located is not None:
        record["located_bbox"] = [round(v, 1) for v in located]
    if not best["ok"]:
        record["reason"] = best["reason"]
    if len(results) > 1:
        record["runner_up"] = {"object_id": results[1]["object_id"],
                               "inliers": results[1]["inliers"]}
    record["_inlier_pixels"] = best["inlier_pixels"]
    return record
