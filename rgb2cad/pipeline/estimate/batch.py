"""The `estimate` stage: a batch of photos in, one PoseResult each out, written as it goes."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from rgb2cad.errors import describe_unexpected
from rgb2cad.geometry.crop import Box
from rgb2cad.images import InputError, image_size, read_image
from rgb2cad.pipeline.estimate.camera import CameraError, CameraOptions
from rgb2cad.pipeline.estimate.config import EstimateConfig
from rgb2cad.pipeline.estimate.detections import Detection, detections_of, read_photo_detections
from rgb2cad.pipeline.estimate.estimator import Estimator
from rgb2cad.pipeline.estimate.features import check_box
from rgb2cad.pipeline.estimate.overlay import draw_estimate, write_png
from rgb2cad.pipeline.estimate.result import (
    PoseResult,
    append_journal,
    check_results_path,
    estimate_key,
    journal_path,
    read_finished,
    write_records,
)

log = logging.getLogger(__name__)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


@dataclass
class EstimateSummary:
    # One per image, in order (with detections: one per detection, the image's in order)
    results: list[PoseResult] = field(default_factory=list)
    failures: int = 0  # images (or detections) that could not be estimated at all
    skipped: int = 0  # those that an earlier run with the same --out had finished

    @property
    def ok(self) -> bool:
        return self.failures == 0


@dataclass(frozen=True)
class _Job:
    """One estimate of a batch: an image with the box given for all (or none), or one of
    its detections (the k-th, best score first)."""

    path: Path
    bbox: Box | None = None
    k: int | None = None
    detection: Detection | None = None

    @property
    def key(self) -> str:
        return estimate_key(str(self.path), self.k)


def _jobs(paths: list[Path], bbox: Box | None, detections: Path | None) -> list[_Job]:
    """The batch's estimates: an image each, or each image's detections (a photo with none
    is skipped, and said so)."""
    if detections is None:
        return [_Job(p, bbox) for p in paths]
    table = read_photo_detections(detections)
    jobs = []
    for p in paths:
        found = detections_of(p, table)
        if not found:
            log.warning("%s: no detection in %s; skipped", p, detections)
        jobs += [_Job(p, None, k, d) for k, d in enumerate(found)]
    return jobs


def find_images(paths: list[Path]) -> list[Path]:
    """The files given, and the images (by suffix) of the folders given, sorted."""
    found = []
    for path in map(Path, paths):
        if path.is_dir():
            found += sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        else:
            found.append(path)
    return found


def run_estimate(images: list[Path], run_dir: Path, repo_path: Path,
                 config: EstimateConfig = EstimateConfig(),
                 camera: CameraOptions = CameraOptions(), bbox: Box | None = None,
                 object_id: str | None = None, out_path: Path | None = None,
                 viz_dir: Path | None = None, device: str = "cpu",
                 on_result: Callable[[PoseResult], None] | None = None, workers: int = 1,
                 progress: bool = False, detections: Path | None = None) -> EstimateSummary:
    """Estimate the pose in every image (files or folders of them) with the model of run_dir
    and the repository at repo_path; `on_result` hears each result as it comes. An image that
    cannot be read or has unusable intrinsics is reported and the batch goes on. With
    out_path, every result is written there (.json or .h5), and noted as it comes in a
    journal beside it: a batch stopped or killed and run again skips the images it had
    finished (those that could not be read are tried again). With viz_dir, an overlay each.
    workers > 1 shares the images among that many processes (results come as they finish;
    the file at out_path keeps the images' order); `progress` shows a bar (on stderr).
    `detections` (a detector's output, pipeline.estimate.detections) estimates each of a
    photo's detections, with its box, mask and object, instead of one pose an image."""
    paths = find_images(images)
    if detections is not None and bbox is not None:
        raise InputError("give --bbox or --detections, not both")
    _check_options(paths, camera, bbox)
    jobs = _jobs(paths, bbox, detections)
    finished: dict[str, dict] = {}
    if out_path is not None:
        check_results_path(out_path)
        finished = {k: r for k, r in read_finished(out_path).items() if r.get("object_id")}
        if finished:
            log.info("%s: %d of the %d estimates are done already; skipping them", out_path,
                     sum(j.key in finished for j in jobs), len(jobs))
    # Loaded here even where workers load their own: a wrong model or object id is told
    # once, plainly, not as a broken pool.
    estimator = Estimator.load(run_dir, repo_path, config,
                               [object_id] if object_id else None, device)
    summary = EstimateSummary()
    todo = [j for j in jobs if j.key not in finished]
    summary.skipped = len(jobs) - len(todo)
    done: dict[str, PoseResult] = {}
    bar = tqdm(total=len(todo), unit="image", disable=not progress or len(todo) < 2,
               dynamic_ncols=True)
    for result in _results(estimator, todo, camera, viz_dir, workers,
                           (run_dir, repo_path, config, object_id, device)):
        summary.failures += result.object_id is None
        done[result.key] = result
        if out_path is not None:
            append_journal(out_path, result.to_json())
        if on_result is not None:
            on_result(result)
        bar.update(1)
    bar.close()
    summary.results = [done[j.key] for j in todo]
    if out_path is not None:
        write_records(out_path, [finished[j.key] if j.key in finished
                                 else done[j.key].to_json() for j in jobs])
        journal_path(out_path).unlink(missing_ok=True)
    return summary


def _results(estimator: Estimator, jobs: list[_Job], camera: CameraOptions,
             viz_dir: Path | None, workers: int, load_args: tuple):
    """Each job's PoseResult: in order in this process, or as they finish in `workers`
    processes (each with its own Estimator, loaded from load_args, and cores / workers
    threads)."""
    if workers <= 1 or len(jobs) < 2:
        for k, job in enumerate(jobs):
            yield _estimate_one(estimator, job, camera, viz_dir, warn=k == 0)
        return
    import multiprocessing
    import os
    from concurrent.futures import ProcessPoolExecutor, as_completed

    threads = max(1, (os.cpu_count() or 1) // workers)
    with ProcessPoolExecutor(workers, multiprocessing.get_context("spawn"),
                             initializer=_start_worker, initargs=(*load_args, threads)) as pool:
        futures = [pool.submit(_worker_estimate, job, camera, viz_dir, k == 0)
                   for k, job in enumerate(jobs)]
        for future in as_completed(futures):
            yield future.result()


# A worker process's Estimator, made once by its initializer.
_WORKER: dict = {}


def _start_worker(run_dir, repo_path, config, object_id, device, threads: int) -> None:
    import torch

    from rgb2cad.processes import die_with_parent

    die_with_parent()
    torch.set_num_threads(threads)
    _WORKER["estimator"] = Estimator.load(run_dir, repo_path, config,
                                          [object_id] if object_id else None, device)


def _worker_estimate(job: _Job, camera: CameraOptions, viz_dir: Path | None,
                     warn: bool) -> PoseResult:
    return _estimate_one(_WORKER["estimator"], job, camera, viz_dir, warn)


def _check_options(paths: list[Path], camera: CameraOptions, bbox: Box | None) -> None:
    """Options that no photo can make right, refused before any work: CameraError for the
    intrinsics, EstimateError for a box that is malformed or outside a photo (from the
    photos' headers). The repository and the object id are Estimator.load's to check."""
    camera.check()
    check_box(bbox)
    if bbox is not None:
        for path in paths:
            try:
                width, height = image_size(path)
            except InputError:
                continue  # reported with the batch, which goes on
            check_box(bbox, width, height, str(path))


def _estimate_one(estimator: Estimator, job: _Job, camera: CameraOptions,
                  viz_dir: Path | None, warn: bool) -> PoseResult:
    """One job's result: its pose, or a failure naming the file and the reason."""
    path, det = job.path, job.detection
    where = str(path) if job.k is None else f"{path} (detection {job.k})"
    try:
        rgb = read_image(path)
        h, w = rgb.shape[:2]
        K = camera.for_image(w, h, warn=warn)
        if det is None:
            result = estimator.estimate(rgb, K, job.bbox)
        else:
            result = estimator.estimate(rgb, K, det.box, det.object_id, det.mask())
    except (InputError, CameraError) as exc:
        log.error("%s", exc if job.k is None else f"{where}: {exc}")
        result = PoseResult.failure(str(path), str(exc))
    except Exception as exc:  # one photo's failure never loses the rest of the batch
        reason = describe_unexpected(exc, where)
        log.error("%s", reason)
        result = PoseResult.failure(str(path), reason)
    result.image = str(path)
    if det is not None:
        result.detection, result.detection_score = job.k, det.score
    if viz_dir is not None and result.object_id is not None:
        repo = estimator.repos[result.object_id]
        name = path.stem if job.k is None else f"{path.stem}_{job.k}"
        write_png(Path(viz_dir) / f"{name}.png",
                  draw_estimate(rgb, repo.outline_vertices, repo.outline_faces, K,
                                result.cam_from_obj, result.inlier_pixels))
    return result
