"""The pose search (beyond the paper): candidates from placed repository views and edge
templates, refined for the fit, then for the edges and the region (scoring)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rgb2cad.cache.repository import ObjectRepository
from rgb2cad.geometry.edge_templates import match_templates, template_pose
from rgb2cad.geometry.edges import MeshEdges, align_edges
from rgb2cad.geometry.pose_search import depth_scan, local_search, place_views_on_mask
from rgb2cad.geometry.viewpoint import geodesic_distances
from rgb2cad.pipeline.estimate.config import EstimateConfig
from rgb2cad.pipeline.estimate.features import PhotoFeatures
from rgb2cad.pipeline.estimate.outline import OutlineCache
from rgb2cad.pipeline.estimate.scoring import (
    edge_scorer,
    hidden_edge_depth,
    region_fit,
    shading_applies,
    shading_fit,
)
from rgb2cad.pipeline.estimate.workers import Workers, workers_for


@dataclass
class Candidate:
    """A pose hypothesis and how well it fits the photo."""

    cam_from_obj: np.ndarray  # (4, 4)
    fit: float
    q: np.ndarray | None = None  # (M,) the PnP's query indices; None for searched poses
    inliers: np.ndarray | None = None  # (I,) indices into q


def distinct_candidates(candidates: list[Candidate], count: int,
                        min_angle: float = np.radians(10.0),
                        min_shift: float = 0.05) -> list[Candidate]:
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


def ranked(candidates: list[Candidate], factor: Callable[[Candidate], float],
           workers: Workers | None = None) -> list[Candidate]:
    """The candidates with their fit times factor(candidate), best first (ties in their
    order), the factors evaluated by the workers (one thread for None)."""
    factors = (workers or Workers(1)).map(factor, candidates)
    out = [Candidate(c.cam_from_obj, c.fit * f, c.q, c.inliers)
           for c, f in zip(candidates, factors, strict=True)]
    return sorted(out, key=lambda c: c.fit, reverse=True)


def placed_view_poses(features: PhotoFeatures, repo: ObjectRepository, centre: np.ndarray,
                      workers: Workers | None = None) -> list[np.ndarray]:
    """The rotation of every repository view, placed with the object point `centre` (3,) on
    the photo's keypoint map (pose_search.place_views_on_mask): pose candidates that need no
    matches; the views shared among the workers' threads (one for None), a compiled call
    each."""
    workers = workers or Workers(1)

    def placed(views: np.ndarray) -> list:
        return place_views_on_mask(repo.outline_vertices, repo.outline_faces,
                                   repo.view_cam_from_obj[views, :3, :3], centre,
                                   features.K_crop, features.input_size, features.prob_map,
                                   10.0 * repo.size, repo.outline_winding)

    shares = np.array_split(np.arange(len(repo.view_cam_from_obj)), workers.threads)
    poses = [pose for share in workers.map(placed, shares) for pose in share]
    return [pose for pose in poses if pose is not None]


def template_candidates(features: PhotoFeatures, repo: ObjectRepository,
                        fit_repo: ObjectRepository, config: EstimateConfig,
                        outlines: OutlineCache, workers: Workers | None = None) -> list[Candidate]:
    """The TemplateConfig.candidates best distinct edge templates on the photo as
    candidates, best first, their fit the template's score (with RegionConfig.rank_templates,
    times rank_fit on fit_repo, the repository with its outline coarsened for fits); none
    without a box or an edge field. The workers (workers_for(config) for None) share the
    views and the ranking."""
    workers = workers or workers_for(config)
    settings = config.templates
    if settings.candidates <= 0 or features.box is None or features.edge_field is None:
        return []
    templates = outlines.templates(repo, config.edges.faces, config.verify.fit_faces,
                                   settings.views, settings.points, config.edges.crease_deg)
    # Neighbouring views match alike: take more, and keep the distinct ones.
    found = match_templates(features.edge_field, templates, features.K_crop, features.box,
                            settings.rolls, config.edges.tau_px[0], 4 * settings.candidates,
                            workers.threads, workers.map)
    found = [Candidate(template_pose(templates, m, features.K_crop), m.score) for m in found]
    if config.region.rank_templates:
        found = ranked(found, lambda c: region_fit(features, fit_repo, c.cam_from_obj, config),
                       workers)
    return distinct_candidates(found, settings.candidates)


def edge_scorers(features: PhotoFeatures, repo: ObjectRepository, edges: MeshEdges,
                 config: EstimateConfig) -> tuple[Callable, Callable]:
    """The edge search's (broad, sharp) edge_scorer at EdgeConfig.tau_px: what they gather
    (the edge field's closeness and chance maps, the kernels' arguments) does not depend on
    the candidates, so it can be made while they are found."""
    return tuple(edge_scorer(features, repo, edges, config, tau) for tau in config.edges.tau_px)


def edge_search(features: PhotoFeatures, repo: ObjectRepository, edges: MeshEdges,
                candidates: list[Candidate], centre: np.ndarray, config: EstimateConfig,
                templated: list[Candidate] = (),
                scorers: tuple[Callable, Callable] | None = None,
                workers: Workers | None = None) -> list[Candidate]:
    """The edge stage of the pose search (EdgeConfig): candidates (best first) and the
    `templated` candidates searched again for edge_scorer's score (the agreement with the
    model's `edges`, the fit and the region agreement); returns the refined ones, their fit
    the sharp stage's score. scorers: edge_scorers' where they are made already; the
    searches shared by the workers (workers_for(config) for None)."""
    settings = config.edges
    broad, sharp = scorers or edge_scorers(features, repo, edges, config)
    workers = workers or workers_for(config)
    if config.region.rank_starts:
        candidates = ranked(candidates, lambda c: region_fit(features, repo, c.cam_from_obj,
                                                             config), workers)
    pool = distinct_candidates(candidates, settings.candidates)
    pool = distinct_candidates(pool + list(templated), len(pool) + len(templated))

    def aligned(pose):
        if settings.icp > 0:
            pose = align_edges(features.edge_field, edges, features.K_crop, pose,
                               hidden_edge_depth(repo), settings.icp)
        return pose, broad(pose)

    def refined(pose_score):
        pose, score, _ = local_search(sharp, pose_score[0], centre,
                                      settings.refine_evaluations,
                                      angle=np.radians(5.0), shift=0.01)
        return Candidate(pose, score)

    shading = shading_applies(features, repo, config)

    def shaded(poses_scores: list) -> list:
        # Best first, times the shading agreement (ShadingConfig) where it applies.
        if shading:
            factors = workers.map(lambda ps: shading_fit(features, repo, ps[0], config),
                                  poses_scores)
            poses_scores = [(pose, score * f) for (pose, score), f in
                            zip(poses_scores, factors, strict=True)]
        return sorted(poses_scores, key=lambda pose_score: pose_score[1], reverse=True)

    starts = shaded(workers.map(aligned, [c.cam_from_obj for c in pool]))
    if settings.starts > 0:
        starts = starts[:settings.starts]
    starts = within_share(starts, settings.start_share)
    # A shaded start's score is not its broad score: the search then scores it anew.
    found = workers.map(lambda pose_score: local_search(
        broad, pose_score[0], centre, settings.evaluations,
        start_score=None if shading else pose_score[1])[:2], starts)
    found = shaded(found)
    results = workers.map(refined, within_share(found[:settings.keep], settings.refine_share))
    out = basin_winner(results, shaded([(c.cam_from_obj, c.fit) for c in results]),
                       np.radians(config.shading.basin_deg))
    if settings.depth_span > 0 and out:
        # The winner's depth by the sharp score alone: a pattern search's depth moves stop
        # at the first peak along the ray, and the shading must not set the depth.
        pose, _ = depth_scan(sharp, out[0].cam_from_obj, centre, settings.depth_span,
                             settings.depth_steps)
        out[0] = Candidate(pose, out[0].fit)
    return out


def basin_winner(results: list[Candidate], shaded: list[tuple[np.ndarray, float]],
                 basin: float) -> list[Candidate]:
    """The edge search's results with their shaded scores (best first): where the best
    shaded pose's rotation lies within `basin` radians of the best unshaded result's, that
    result (the edges' pose, whose depth the shading does not move) takes the lead with
    the best shaded score. So the shading picks the rotation and the edges place it."""
    if not results or not shaded:
        return [Candidate(pose, score) for pose, score in shaded]
    edges_best = max(results, key=lambda c: c.fit).cam_from_obj
    pose, score = shaded[0]
    near = geodesic_distances(edges_best[:3, :3], pose[None, :3, :3])[0] < basin
    out = [Candidate(p, s) for p, s in shaded]
    if near:
        out[0] = Candidate(edges_best, score)
    return out


def within_share(poses_scores: list[tuple[np.ndarray, float]],
                 share: float) -> list[tuple[np.ndarray, float]]:
    """The (pose, score) pairs whose score is at least `share` of the best one's, in their
    order (all for share 0)."""
    if not poses_scores:
        return []
    best = max(score for _, score in poses_scores)
    return [(pose, score) for pose, score in poses_scores if score >= share * best]
