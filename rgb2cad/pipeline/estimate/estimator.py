"""The estimation loop for one photo, and the Estimator that keeps a model, a repository and
what it derives from them in memory between photos (docs/api.md)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from threadpoolctl import ThreadpoolController

from rgb2cad.cache.repository import ObjectRepository, read_attrs, read_repository
from rgb2cad.geometry.crop import Box, bbox_of_mask
from rgb2cad.geometry.viewpoint import angles_from_rotation
from rgb2cad.model.checkpoint import LoadedModel, load_model, model_sha256
from rgb2cad.pipeline.estimate.config import EstimateConfig
from rgb2cad.pipeline.estimate.features import (
    EstimateError,
    PhotoFeatures,
    locate_object,
    photo_features,
)
from rgb2cad.pipeline.estimate.matching import match_object
from rgb2cad.pipeline.estimate.outline import OutlineCache
from rgb2cad.pipeline.estimate.result import PoseResult
from rgb2cad.pipeline.estimate.scoring import presence
from rgb2cad.pipeline.estimate.shortlist import CatalogueIndex, catalogue_index
from rgb2cad.pipeline.estimate.solve import solve_object
from rgb2cad.pipeline.estimate.workers import Workers, workers_for


def estimate_image(model: LoadedModel, image: np.ndarray, K: np.ndarray,
                   repos: dict[str, ObjectRepository], bbox: Box | None = None,
                   config: EstimateConfig = EstimateConfig(),
                   outlines: OutlineCache | None = None,
                   index: CatalogueIndex | None = None,
                   workers: Workers | None = None,
                   mask: np.ndarray | None = None) -> PoseResult:
    """Pose of the best-matching object of `repos` in one photo (H, W, 3) uint8 (or depth
    map (H, W), see photo_features) with intrinsics K (3, 3). Without a bbox a colour
    photo's object is located first (LocateConfig). `outlines` keeps what is derived from
    the repositories' meshes between calls (an Estimator passes its own); `index`
    shortlists the objects of a large catalogue that are matched (shortlist); `workers` share
    its stages' work (an Estimator passes its own; workers_for(config) for None).
    Estimator.estimate also holds numpy's BLAS to one thread around it, which a direct caller
    may want too. `mask` (H, W) bool, a detector's mask of the object, steers the fits and
    the keypoints (MaskConfig) and gives the box where there is none."""
    outlines = outlines or OutlineCache()
    workers = workers or workers_for(config)
    if mask is not None and bbox is None:
        bbox = bbox_of_mask(mask)
        if bbox is None:
            raise EstimateError("the mask is empty: give the object's mask or its box")
    features = photo_features(model, image, K, bbox, config, mask)
    located = None
    if bbox is None and config.locate.enabled and image.ndim == 3:
        located = locate_object(features, image, K, config.locate)
        if located is not None:
            seconds = features.seconds
            features = photo_features(model, image, K, located, config)
            features.seconds += seconds
    candidates = repos
    t0 = time.perf_counter()
    if index is not None and len(repos) >= max(1, config.catalogue.index_from):
        candidates = {oid: repos[oid] for oid in index.shortlist(features.descriptors,
                                                                  config.catalogue)
                      if oid in repos}
    # The objects in threads: numpy's BLAS, on one thread in an estimate (Estimator), would
    # match a catalogue's objects one core at a time.
    matched = workers.map(lambda repo: match_object(features, repo, config.matching),
                          list(candidates.values()))
    matching = time.perf_counter() - t0
    matched.sort(key=lambda m: m.score, reverse=True)
    # PnP for the best-matching few only: a catalogue of 100 costs 100 matchings, not 100 PnPs.
    results = _solve_candidates(features, matched[:config.matching.pnp_candidates], K, config,
                                outlines, workers)
    best = results[0]
    ok, reason = best.ok, best.reason
    evidence = None
    if ok and config.verify.enabled:
        evidence = object_presence(features, repos[best.object_id], best.cam_from_obj, config,
                                   outlines)
    if evidence is not None and evidence < config.verify.min_score:
        ok, reason = False, (f"object not found: evidence {evidence:.3f} is below the "
                             f"{config.verify.min_score:g} of --min-score")
    az, el, inplane = angles_from_rotation(best.cam_from_obj[:3, :3],
                                           repos[best.object_id].up_axis)
    runner_up = None
    if len(results) > 1:
        runner_up = {"object_id": results[1].object_id, "inliers": results[1].inliers}
    return PoseResult(
        best.object_id, ok, best.cam_from_obj, az, el, inplane, best.inliers,
        best.matches, best.fit,
        {"network": features.seconds,
         "matching": matching,
         "pnp": sum(r.seconds_pnp for r in results)},
        reason, runner_up, located, best.inlier_pixels, evidence=evidence)


def _solve_candidates(features: PhotoFeatures, matched: list, K: np.ndarray,
                      config: EstimateConfig, outlines: OutlineCache,
                      workers: Workers | None = None) -> list:
    """The candidate objects' poses (ObjectPose), best first. With several candidates and
    the search on, each is first solved without the search (PnP and the fit), and only
    those within CatalogueConfig.search_doubt of the best such fit are searched: the search
    costs a hundred times the rest. The searched rank before the others."""
    workers = workers or workers_for(config)
    doubt = config.catalogue.search_doubt
    if (len(matched) < 2 or config.search.candidates <= 0 or not config.verify.enabled
            or doubt <= 0):
        results = [solve_object(features, m, K, config, outlines, workers=workers)
                   for m in matched]
        return sorted(results, key=lambda r: (r.ok, r.score), reverse=True)
    solved: dict = {}  # the PnP candidates of the cheap solve, which the search reuses
    cheap = [solve_object(features, m, K, config.replace(search__candidates=0), outlines, solved,
                          workers) for m in matched]
    top = max((r.score for r in cheap if r.ok), default=None)
    searched, rest = [], []
    for m, r in zip(matched, cheap, strict=True):
        if top is not None and r.ok and r.score >= doubt * top:
            searched.append(solve_object(features, m, K, config, outlines, solved, workers))
            searched[-1].seconds_pnp += r.seconds_pnp
        else:
            rest.append(r)
    return (sorted(searched, key=lambda r: (r.ok, r.score), reverse=True)
            + sorted(rest, key=lambda r: (r.ok, r.score), reverse=True))


def object_presence(features: PhotoFeatures, repo: ObjectRepository, cam_from_obj: np.ndarray,
                    config: EstimateConfig, outlines: OutlineCache) -> float | None:
    """scoring.presence of `repo`'s object at a pose, on the meshes the searches use."""
    edges = outlines.edges(repo, config.edges.faces, config.verify.fit_faces,
                           config.edges.crease_deg)
    return presence(features, outlines.fit_repository(repo, config.verify.fit_faces), edges,
                    cam_from_obj, config)


class Estimator:
    """A trained model and a descriptor repository, loaded once, answering photo after photo.

        estimator = Estimator.load("runs/mine", "repo.h5")
        result = estimator.estimate(rgb, K, bbox=(x0, y0, x1, y1))
        result.cam_from_obj, result.ok, result.to_json()
    """

    def __init__(self, model: LoadedModel, repos: dict[str, ObjectRepository],
                 config: EstimateConfig = EstimateConfig(),
                 index: CatalogueIndex | None = None):
        self.model, self.repos, self.config = model, repos, config
        self.outlines = OutlineCache()
        self.index = index
        self.workers = workers_for(config)  # started once: a photo has a dozen parallel stages
        # numpy's BLAS (OpenBLAS) spins its idle threads for some 0.1 s after each threaded
        # call (a matching's similarities), taking a core from the searches: an estimate
        # keeps BLAS on one thread and parallelises its own work (SearchConfig.threads).
        self._blas = ThreadpoolController().select(user_api="blas")
        if index is None and 0 < config.catalogue.index_from <= len(repos):
            self.index = CatalogueIndex.build(
                lambda: ((oid, r.descriptors) for oid, r in repos.items()), config.catalogue)

    @classmethod
    def load(cls, run_dir: Path, repo_path: Path, config: EstimateConfig = EstimateConfig(),
             object_ids: list[str] | None = None, device: str = "cpu") -> Estimator:
        """From a training run folder (or its model.pt) and the repository exported with it;
        EstimateError where the repository was exported with another model. Raises
        FileNotFoundError, KeyError (an unknown object id) or OSError as the readers do."""
        # The repository first: a damaged one or an unknown object id is told before the
        # model's seconds of loading.
        repos = read_repository(repo_path, object_ids)
        model = load_model(run_dir, device)
        exported_with = read_attrs(repo_path)
        if exported_with.get("model_sha256") != model_sha256(model):
            raise EstimateError(
                f"{repo_path}: exported with another model ({exported_with.get('model_path')});"
                f" run `rgb2cad export --model {run_dir} --out {repo_path}` first")
        # The whole catalogue's index is cached beside the file; a subset's is built in
        # __init__ from the descriptors just read.
        index = None if object_ids else catalogue_index(repo_path, config.catalogue)
        return cls(model, repos, config, index)

    def estimate(self, image: np.ndarray, K: np.ndarray, bbox: Box | None = None,
                 object_id: str | None = None, mask: np.ndarray | None = None) -> PoseResult:
        """The pose in one photo (H, W, 3) uint8 RGB with intrinsics K (3, 3), pixels; of
        `object_id` only, or of the best-matching object of the repository. bbox (x0, y0,
        x1, y1) is the object's box where a detector gives one, and mask (H, W) bool its
        mask where it gives one (MaskConfig); without either the object is located first."""
        if not self.repos:
            raise EstimateError("the repository holds no objects; run `rgb2cad export`")
        if object_id is None:
            repos = self.repos
        elif object_id in self.repos:
            repos = {object_id: self.repos[object_id]}
        else:
            raise EstimateError(f"unknown object id {object_id!r}; the repository holds "
                                f"{', '.join(sorted(self.repos)[:10])}")
        with self._blas.limit(limits=1):
            return estimate_image(self.model, image, np.asarray(K, dtype=np.float64), repos,
                                  bbox, self.config, self.outlines, self.index, self.workers,
                                  None if mask is None else np.asarray(mask, dtype=bool))
