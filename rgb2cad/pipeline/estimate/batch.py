"""The `estimate` stage: a batch of photos in, one PoseResult each out, written as it goes."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from rgb2cad.geometry.crop import Box
from rgb2cad.images import InputError, read_image
from rgb2cad.pipeline.estimate.camera import CameraError, CameraOptions
from rgb2cad.pipeline.estimate.config import EstimateConfig
from rgb2cad.pipeline.estimate.estimator import Estimator
from rgb2cad.pipeline.estimate.overlay import draw_estimate, write_png
from rgb2cad.pipeline.estimate.result import PoseResult, write_results

log = logging.getLogger(__name__)
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


@dataclass
class EstimateSummary:
    results: list[PoseResult] = field(default_factory=list)  # one per image, in order
    failures: int = 0  # images that could not be estimated at all

    @property
    def ok(self) -> bool:
        return self.failures == 0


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
                 on_result: Callable[[PoseResult], None] | None = None) -> EstimateSummary:
    """Estimate the pose in every image (files or folders of them) with the model of run_dir
    and the repository at repo_path; `on_result` hears each result as it comes. An image that
    cannot be read or has unusable intrinsics is reported and the batch goes on. With
    out_path, every result is written there (.json or .h5); with viz_dir, an overlay each."""
    estimator = Estimator.load(run_dir, repo_path, config,
                               [object_id] if object_id else None, device)
    summary = EstimateSummary()
    for path in find_images(images):
        try:
            rgb = read_image(path)
            h, w = rgb.shape[:2]
            K = camera.for_image(w, h, warn=not summary.results)
            result = estimator.estimate(rgb, K, bbox)
        except (InputError, CameraError) as exc:
            summary.failures += 1
            result = PoseResult.failure(str(path), str(exc))
            log.error("%s", exc)
        else:
            result.image = str(path)
            if viz_dir is not None:
                repo = estimator.repos[result.object_id]
                write_png(Path(viz_dir) / f"{path.stem}.png",
                          draw_estimate(rgb, repo.outline_vertices, repo.outline_faces, K,
                                        result.cam_from_obj, result.inlier_pixels))
        summary.results.append(result)
        if on_result is not None:
            on_result(result)
    if out_path is not None:
        write_results(out_path, summary.results)
    return summary
