"""One object's pose in a photo: RANSAC + PnP on its match hypotheses, verified, searched."""

from __future__ import annotations

import time

import numpy as np

from rgb2cad.cache.repository import ObjectRepository
from rgb2cad.geometry.camera import project
from rgb2cad.geometry.pnp import solve_pnp_ransac
from rgb2cad.geometry.pose_search import local_search
from rgb2cad.pipeline.estimate.config import EstimateConfig
from rgb2cad.pipeline.estimate.features import PhotoFeatures
from rgb2cad.pipeline.estimate.matching import Matches, view_hypotheses
from rgb2cad.pipeline.estimate.outline import OutlineCache, outline_centre
from rgb2cad.pipeline.estimate.result import ObjectPose
from rgb2cad.pipeline.estimate.scoring import fit_scorer, pose_fit
from rgb2cad.pipeline.estimate.search import (
    Candidate,
    edge_scorers,
    edge_search,
    placed_view_poses,
    template_candidates,
)
from rgb2cad.pipeline.estimate.workers import Workers, workers_for

Hypothesis = tuple[np.ndarray, np.ndarray]  # (query indices (M,), repository indices (M,))


def _reprojection_inliers(features: PhotoFeatures, repo: ObjectRepository,
                          hypotheses: list[Hypothesis], K: np.ndarray,
                          cam_from_obj: np.ndarray, config: EstimateConfig):
    """The distinct matches of all hypotheses, and which of them (indices) a pose reprojects
    within the RANSAC threshold."""
    pairs = np.unique(np.concatenate([np.stack([q, r], axis=1) for q, r in hypotheses]
                                     + [np.zeros((0, 2), int)]).astype(int), axis=0)
    q, r = pairs[:, 0], pairs[:, 1]
    if len(pairs) == 0:
        return q, np.zeros(0, int)
    error = np.linalg.norm(project(K, cam_from_obj, repo.xyz[r]) - features.pixels[q], axis=1)
    return q, np.flatnonzero(error < config.matching.threshold_cells * features.cell_px)


def _pnp_candidates(features: PhotoFeatures, repo: ObjectRepository,
                    hypotheses: list[Hypothesis], K: np.ndarray, config: EstimateConfig,
                    workers: Workers) -> tuple[list[Candidate], list[str]]:
    """RANSAC + PnP on each hypothesis (the first with `iterations`, the others with
    `hypothesis_iterations`), shared by the workers: the poses found, with their fit, and
    why the others failed."""
    matching = config.matching

    def solved(k: int):
        q, r = hypotheses[k]
        iterations = matching.iterations if k == 0 else matching.hypothesis_iterations
        result = solve_pnp_ransac(repo.xyz[r], features.pixels[q], K,
                                  matching.threshold_cells * features.cell_px, iterations,
                                  matching.min_inliers, matching.refine,
                                  local_optimisation=matching.local_optimisation)
        if not result.ok:
            return result.reason
        fit = pose_fit(features, repo, result.cam_from_obj) if config.verify.enabled else 1.0
        return Candidate(result.cam_from_obj, fit, q, result.inliers)

    # USAC's seed is fixed, so the threads find what one would (OpenCV holds no lock).
    outcomes = workers.map(solved, range(len(hypotheses)))
    return ([o for o in outcomes if isinstance(o, Candidate)],
            [o for o in outcomes if isinstance(o, str)])


def solve_hypotheses(features: PhotoFeatures, repo: ObjectRepository,
                     hypotheses: list[Hypothesis], K: np.ndarray, config: EstimateConfig,
                     outlines: OutlineCache | None = None, solved: dict | None = None,
                     workers: Workers | None = None) -> ObjectPose:
    """RANSAC + PnP on each (query, repository) hypothesis; with verify, the pose search
    (SearchConfig) adds its candidates, and on a colour photo the edge search (with the edge
    templates' candidates) replaces them by its refined ones. The winner: with verify the
    best fit (pose_fit, or the edge search's score after it), else the most inliers; ties go
    to the most inliers. A searched pose's inliers are those of all hypotheses' matches that
    it reprojects within the RANSAC threshold. `solved` keeps the PnP candidates per object
    id between a catalogue's cheap solve and its search (the same hypotheses and settings).
    The workers (workers_for(config) for None) share the stages' work."""
    outlines = outlines or OutlineCache()
    workers = workers or workers_for(config)
    full_outline = repo
    repo = outlines.fit_repository(repo, config.verify.fit_faces)
    verify = config.verify.enabled
    searching = (verify and config.search.candidates > 0
                 and features.prob_map is not None and len(repo.outline_faces) > 0)
    edge_stage = searching and config.edges.candidates > 0 and features.crop is not None
    if edge_stage:
        edges = outlines.edges(full_outline, config.edges.faces, config.verify.fit_faces,
                               config.edges.crease_deg)
        # The templates and the edge scorers need neither the PnPs nor the fit's search: made
        # meanwhile, they fill what the cores leave idle there (a stage's last search, the
        # Python between).
        templated = workers.background(lambda: template_candidates(
            features, full_outline, repo, config, outlines, workers))
        scorers = workers.background(lambda: edge_scorers(features, repo, edges, config))
    if solved is not None and repo.object_id in solved:
        candidates, reasons = (list(found) for found in solved[repo.object_id])
    else:
        candidates, reasons = _pnp_candidates(features, repo, hypotheses, K, config, workers)
        if solved is not None:
            solved[repo.object_id] = (list(candidates), list(reasons))
    centre = outline_centre(repo)

    def key(c: Candidate):
        count = -1 if c.inliers is None else len(c.inliers)
        return (c.fit, count) if verify else (count,)

    if searching:
        placed = placed_view_poses(features, repo, centre, workers)
        candidates += [Candidate(p, fit) for p, fit in zip(
            placed, workers.map(lambda p: pose_fit(features, repo, p), placed),
            strict=True)]
        candidates.sort(key=key, reverse=True)

        fit = fit_scorer(features, repo)

        def searched(start: Candidate) -> Candidate:
            pose, value, _ = local_search(fit, start.cam_from_obj, centre,
                                          config.search.evaluations)
            return Candidate(pose, value)

        candidates += workers.map(searched, candidates[:config.search.candidates])
    if edge_stage:
        candidates.sort(key=key, reverse=True)
        candidates = edge_search(features, repo, edges, candidates, centre, config,
                                 templated.result(), scorers.result(), workers)
    if not candidates:
        return ObjectPose(repo.object_id, False, np.eye(4), 0,
                          int(len(hypotheses[0][0])) if hypotheses else 0,
                          0.0 if verify else 1.0, 0.0,
                          reasons[0] if reasons else "no match hypotheses", np.zeros((0, 2)))
    best = max(candidates, key=key)
    if best.q is None:
        best.q, best.inliers = _reprojection_inliers(features, repo, hypotheses, K,
                                                     best.cam_from_obj, config)
    return ObjectPose(repo.object_id, True, best.cam_from_obj, int(len(best.inliers)),
                      int(len(best.q)), float(best.fit),
                      float(best.fit if verify else len(best.inliers)), "",
                      features.pixels[best.q][best.inliers])


def solve_object(features: PhotoFeatures, matched: Matches, K: np.ndarray,
                 config: EstimateConfig, outlines: OutlineCache,
                 solved: dict | None = None, workers: Workers | None = None) -> ObjectPose:
    """Pose of one object: its voted views' matches and its view hypotheses solved and
    verified (solve_hypotheses, `solved` and `workers` as its), with the stage timings."""
    t0 = time.perf_counter()
    hypotheses = [(matched.q, matched.r),
                  *view_hypotheses(features, matched, config.matching)]
    t1 = time.perf_counter()
    out = solve_hypotheses(features, matched.repo, hypotheses, K, config, outlines, solved,
                           workers)
    out.seconds_matching = matched.seconds + t1 - t0
    out.seconds_pnp = time.perf_counter() - t1
    return out
