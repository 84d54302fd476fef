"""Every method on every instance of a data set: `ours` (keypoints, matching, RANSAC + PnP
and the search), `template` (the repository view whose global feature is nearest to the
photo's; its rotation is the estimate) and `random` (chance)."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rgb2cad.cache.repository import ObjectRepository
from rgb2cad.geometry.metrics import FAILED, pose_errors
from rgb2cad.images import InputError
from rgb2cad.model.checkpoint import LoadedModel
from rgb2cad.pipeline.datasets import Instance
from rgb2cad.pipeline.estimate import EstimateConfig, Estimator, photo_features

log = logging.getLogger(__name__)
METHODS = ("ours", "template", "random")


@dataclass
class InstanceResult:
    instance: Instance
    method: str
    ok: bool
    cam_from_obj: np.ndarray  # (4, 4) estimate (identity when not ok)
    errors: dict  # pose_errors, or FAILED
    seconds: float
    inliers: int = 0
    keypoints: np.ndarray | None = None  # inlier pixels, for overlays
    reason: str = ""


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A rotation drawn uniformly (Haar) from SO(3)."""
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def translation_from_box(K: np.ndarray, bbox, size: float) -> np.ndarray:
    """A rough translation: the box centre's ray at the depth where `size` spans the box."""
    x0, y0, x1, y1 = bbox
    z = K[0, 0] * size / max(x1 - x0, y1 - y0, 1.0) * 0.7
    return z * np.linalg.inv(K) @ np.array([(x0 + x1) / 2, (y0 + y1) / 2, 1.0])


def estimate_instance(method: str, estimator: Estimator, image: np.ndarray, inst: Instance,
                      rng: np.random.Generator) -> InstanceResult:
    """One method's estimate of one instance, with its errors against the ground truth."""
    start = time.perf_counter()
    repo = estimator.repos[inst.object_id]
    pose = np.eye(4)
    if method == "ours":
        found = estimator.estimate(image, inst.K, inst.bbox, inst.object_id)
        pose = found.cam_from_obj.copy()
        ok, inliers, kps, reason = found.ok, found.inliers, found.inlier_pixels, found.reason
    else:
        if method == "template":
            feats = photo_features(estimator.model, image, inst.K, inst.bbox, estimator.config)
            best = int(np.argmax(repo.view_global @ feats.global_descriptor))
            pose[:3, :3] = repo.view_cam_from_obj[best, :3, :3]
        else:
            pose[:3, :3] = random_rotation(rng)
        pose[:3, 3] = translation_from_box(inst.K, inst.bbox, repo.size)
        ok, inliers, kps, reason = True, 0, None, ""
    seconds = time.perf_counter() - start
    errors = pose_errors(pose[:3, :3], inst.cam_from_obj[:3, :3], repo.up_axis) if ok else FAILED
    return InstanceResult(inst, method, ok, pose, errors, seconds, inliers, kps, reason)


def run_evaluation(instances: list[Instance], repos: dict[str, ObjectRepository],
                   model: LoadedModel | None, methods: tuple[str, ...],
                   config: EstimateConfig = EstimateConfig(), progress: bool = True,
                   seed: int = 0, modality: str = "rgb") -> dict[str, list[InstanceResult]]:
    """Results per method for every instance whose object is in `repos`; an unreadable image
    is reported and skipped. modality "depth" runs the depth branch on the data set's depth
    images: the depth-to-depth upper bound of the RGB transfer."""
    from tqdm import tqdm

    missing = sorted({i.object_id for i in instances} - set(repos))
    if missing:
        log.warning("objects not in the repository, their instances skipped: %s",
                    ", ".join(missing[:10]))
    todo = [i for i in instances if i.object_id in repos]
    estimator = Estimator(model, repos, config)
    results: dict[str, list[InstanceResult]] = {m: [] for m in methods}
    rng = np.random.default_rng(seed)
    images: dict[Path | None, np.ndarray] = {}
    for inst in tqdm(todo, unit="instance", disable=not progress, dynamic_ncols=True):
        source = inst.image if modality == "rgb" else inst.depth
        try:
            if source not in images or source is None:
                images.clear()  # instances come grouped by image: keep one in memory
                images[source] = inst.read(modality)
            image = images[source]
        except InputError as exc:
            log.error("%s", exc)
            continue
        for method in methods:
            results[method].append(estimate_instance(method, estimator, image, inst, rng))
    return results
