"""Every method on every instance of a data set: `ours` (keypoints, matching, RANSAC + PnP
and the search), `template` (the repository view whose global feature is nearest to the
photo's; its rotation is the estimate) and `random` (chance)."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from rgb2cad.cache.repository import ObjectRepository
from rgb2cad.geometry.metrics import FAILED, pose_errors, translation_errors
from rgb2cad.images import InputError
from rgb2cad.model.checkpoint import LoadedModel
from rgb2cad.pipeline.datasets import Instance
from rgb2cad.pipeline.estimate import EstimateConfig, Estimator, photo_features
from rgb2cad.pipeline.estimate.detections import decode_rle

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
    fit: float | None = None  # ours: how well the pose fits the photo (PoseResult.fit)
    evidence: float | None = None  # ours: its evidence above chance (PoseResult.evidence)
    # The BOP CSV's confidence, which ranks an image's estimates of one object: the
    # detection's score times ours' evidence (or fit); None where there is no pose.
    score: float | None = None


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
    pose, fit, evidence = np.eye(4), None, None
    if method == "ours":
        segmentation = inst.key.get("segmentation")  # a detection's mask (evaluate.bop)
        mask = decode_rle(segmentation) if segmentation else None
        found = estimator.estimate(image, inst.K, inst.bbox, inst.object_id, mask)
        pose = found.cam_from_obj.copy()
        ok, inliers, kps, reason = found.ok, found.inliers, found.inlier_pixels, found.reason
        fit, evidence = found.fit, found.evidence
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
    errors = ({**pose_errors(pose[:3, :3], inst.cam_from_obj[:3, :3], repo.up_axis,
                             inst.symmetries),
               **translation_errors(pose[:3, 3], inst.cam_from_obj[:3, 3])} if ok else FAILED)
    support = evidence if evidence is not None else (fit if fit is not None else 1.0)
    posed = method != "ours" or found.object_id is not None
    score = inst.key.get("det_score", 1.0) * max(support, 1e-6) if posed else None
    return InstanceResult(inst, method, ok, pose, errors, seconds, inliers, kps, reason, fit,
                          evidence, score)


def _by_image(instances: list[Instance], modality: str) -> list[list[Instance]]:
    """Runs of consecutive instances that share an image (data sets list them so)."""
    groups: list[list[Instance]] = []
    previous = None
    for inst in instances:
        source = inst.image if modality == "rgb" else inst.depth
        if groups and source is not None and source == previous:
            groups[-1].append(inst)
        else:
            groups.append([inst])
        previous = source
    return groups


def _evaluate_group(group: list[Instance], estimator: Estimator, methods: tuple[str, ...],
                    modality: str, rng: np.random.Generator) -> list[InstanceResult]:
    """Every method on every instance of one image; none where the image is unreadable."""
    try:
        image = group[0].read(modality)
    except InputError as exc:
        log.error("%s", exc)
        return []
    return [estimate_instance(method, estimator, image, inst, rng)
            for inst in group for method in methods]


# A worker process's Estimator, made once by its initializer: a model and repositories are
# too large to send with every image.
_WORKER: dict = {}


def _start_worker(model_path, device, repos, config, threads: int,
                  own_process: bool = True) -> None:
    """A worker's Estimator; a process of our own pool dies with its parent (a Ray actor's
    life is Ray's)."""
    import torch

    from rgb2cad.model.checkpoint import load_model
    from rgb2cad.processes import die_with_parent

    if own_process:
        die_with_parent()
    torch.set_num_threads(threads)
    model = None if model_path is None else load_model(model_path, device)
    _WORKER["estimator"] = Estimator(model, repos, config)


def _worker_group(index: int, group, methods, modality, seed: int):
    rng = np.random.default_rng([seed, index])  # the same draws however images are shared
    return index, _evaluate_group(group, _WORKER["estimator"], methods, modality, rng)


def run_evaluation(instances: list[Instance], repos: dict[str, ObjectRepository],
                   model: LoadedModel | None, methods: tuple[str, ...],
                   config: EstimateConfig = EstimateConfig(), progress: bool = True,
                   seed: int = 0, modality: str = "rgb",
                   workers: int = 1, ray: str | None = None,
                   ray_cpus: int = 1) -> dict[str, list[InstanceResult]]:
    """Results per method for every instance whose object is in `repos`; an unreadable image
    is reported and skipped. modality "depth" runs the depth branch on the data set's depth
    images: the depth-to-depth upper bound of the RGB transfer. workers > 1 shares the
    images among that many processes (each with cores / workers threads), or with `ray`
    (auto or an address) among that many Ray actors of ray_cpus CPUs (ray_eval)."""
    from tqdm import tqdm

    missing = sorted({i.object_id for i in instances} - set(repos))
    if missing:
        log.warning("objects not in the repository, their instances skipped: %s",
                    ", ".join(missing[:10]))
    groups = _by_image([i for i in instances if i.object_id in repos], modality)
    bar = tqdm(total=sum(map(len, groups)), unit="instance", disable=not progress,
               dynamic_ncols=True)
    found: list[list[InstanceResult]] = [[] for _ in groups]
    device = "cpu" if model is None else str(next(model.net.parameters()).device)
    model_path = None if model is None else model.path
    if ray:
        from rgb2cad.pipeline.evaluate.ray_eval import ray_groups

        init = (model_path, device, repos, config, ray_cpus)
        for k, rows in ray_groups(groups, _start_worker, _worker_group, init, methods,
                                  modality, seed, ray, workers, ray_cpus):
            found[k] = rows
            bar.update(len(groups[k]))
    elif workers <= 1 or len(groups) < 2:
        estimator, rng = Estimator(model, repos, config), np.random.default_rng(seed)
        for k, group in enumerate(groups):
            found[k] = _evaluate_group(group, estimator, methods, modality, rng)
            bar.update(len(group))
    else:
        import multiprocessing
        import os
        from concurrent.futures import ProcessPoolExecutor, as_completed

        threads = max(1, (os.cpu_count() or 1) // workers)
        init = (model_path, device, repos, config, threads)
        with ProcessPoolExecutor(workers, multiprocessing.get_context("spawn"),
                                 initializer=_start_worker, initargs=init) as pool:
            futures = [pool.submit(_worker_group, k, g, methods, modality, seed)
                       for k, g in enumerate(groups)]
            for future in as_completed(futures):
                k, found[k] = future.result()
                bar.update(len(groups[k]))
    bar.close()
    results: dict[str, list[InstanceResult]] = {m: [] for m in methods}
    for rows in found:
        for r in rows:
            results[r.method].append(r)
    return results
