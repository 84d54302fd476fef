"""`rgb2cad evaluate`: the paper's metrics on an annotated data set, beside baselines.

Methods: `ours` (keypoints, matching, RANSAC + PnP), `template` (the repository view whose
global feature is nearest to the photo's; its rotation is the estimate) and `random` (chance).
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rgb2cad.cache.atomic import write_text_atomic
from rgb2cad.cache.repository import ObjectRepository
from rgb2cad.geometry.metrics import FAILED, pose_errors, summarize
from rgb2cad.model.checkpoint import LoadedModel
from rgb2cad.pipeline.datasets import Instance
from rgb2cad.pipeline.estimate import (
    EstimateConfig,
    EstimateError,
    estimate_image,
    photo_features,
)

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


def estimate_instance(method: str, model: LoadedModel | None, image: np.ndarray, inst: Instance,
                      repo: ObjectRepository, config: EstimateConfig,
                      rng: np.random.Generator) -> InstanceResult:
    start = time.perf_counter()
    pose = np.eye(4)
    if method == "ours":
        rec = estimate_image(model, image, inst.K, {repo.object_id: repo}, inst.bbox, config)
        pose[:3, :3], pose[:3, 3] = rec["R"], rec["t"]
        ok, inliers, kps, reason = rec["ok"], rec["inliers"], rec["_inlier_pixels"], \
            rec.get("reason", "")
    else:
        if method == "template":
            feats = photo_features(model, image, inst.K, inst.bbox, config)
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
        except EstimateError as exc:
            log.error("%s", exc)
            continue
        for method in methods:
            results[method].append(estimate_instance(method, model, image, inst,
                                                     repos[inst.object_id], config, rng))
    return results


def tables(results: dict[str, list[InstanceResult]], group_by: str = "object") -> dict:
    """{method: {group: summary, ..., "overall": summary}}; group by object id or category."""
    out = {}
    for method, rows in results.items():
        groups: dict[str, list[dict]] = {}
        for r in rows:
            key = r.instance.key.get("category") if group_by == "category" else None
            groups.setdefault(key or r.instance.object_id, []).append(r.errors)
        out[method] = {g: summarize(e) for g, e in sorted(groups.items())}
        out[method]["overall"] = summarize([r.errors for r in rows])
    return out


def markdown_table(summary: dict) -> str:
    """The paper's table: Az., El., Pl. accuracy at pi/6, Acc_pi/6 and MedErr (radians)."""
    lines = ["| method | object | n | Az. | El. | Pl. | Acc_pi/6 | MedErr |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for method, groups in summary.items():
        for group, s in groups.items():
            if not s.get("n"):
                continue
            lines.append(f"| {method} | {group} | {s['n']} | {s['az_acc']:.2f} | "
                         f"{s['el_acc']:.2f} | {s['pl_acc']:.2f} | {s['acc_pi6']:.2f} | "
                         f"{s['med_err']:.3f} |")
    return "\n".join(lines) + "\n"


def bop_csv(rows: list[InstanceResult]) -> str:
    """BOP results: scene_id,im_id,obj_id,score,R,t,time (R row-major, t in model units)."""
    lines = ["scene_id,im_id,obj_id,score,R,t,time"]
    per_image: dict[tuple, float] = {}
    for r in rows:
        k = r.instance.key
        if "scene_id" in k:
            per_image[(k["scene_id"], k["im_id"])] = per_image.get((k["scene_id"], k["im_id"]),
                                                                   0.0) + r.seconds
    for r in rows:
        k = r.instance.key
        if "scene_id" not in k or not r.ok:
            continue
        R = " ".join(f"{v:.6f}" for v in r.cam_from_obj[:3, :3].ravel())
        t = " ".join(f"{v:.4f}" for v in r.cam_from_obj[:3, 3])
        lines.append(f"{k['scene_id']},{k['im_id']},{k['obj_id']},{max(r.inliers, 1)},{R},{t},"
                     f"{per_image[(k['scene_id'], k['im_id'])]:.4f}")
    return "\n".join(lines) + "\n"


def write_outputs(out_dir: Path, results: dict[str, list[InstanceResult]], summary: dict) -> None:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out_dir / "metrics.json", json.dumps(summary, indent=1) + "\n")
    write_text_atomic(out_dir / "metrics.md", markdown_table(summary))
    per_instance = [{"method": m, "image": str(r.instance.image),
                     "object_id": r.instance.object_id, "ok": r.ok, "inliers": r.inliers,
                     "errors": r.errors, "R": r.cam_from_obj[:3, :3].tolist(),
                     "t": r.cam_from_obj[:3, 3].tolist(), "reason": r.reason,
                     "seconds": r.seconds, **r.instance.key}
                    for m, rows in results.items() for r in rows]
    write_text_atomic(out_dir / "results.json", json.dumps(per_instance, indent=1) + "\n")
    for method, rows in results.items():
        if any("scene_id" in r.instance.key for r in rows):
            write_text_atomic(out_dir / f"bop_{method}.csv", bop_csv(rows))
