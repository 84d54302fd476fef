"""The BOP Challenge's protocol: its target list, a detector's output, and its scores.

`bop_requests` turns the targets (`test_targets_bop19.json`: for each image and object, the
number of instances to find) into the instances to estimate: with detections, the
`inst_count` best-scoring detections of that object in that image (the BOP rules), each
with its box and mask; without, the `inst_count` most visible annotated instances with their
visible boxes. `bop_scores` matches the estimates to the ground truth as the BOP toolkit
does and gives AR_MSSD and AR_MSPD (geometry.bop_metrics). VSD needs the test photos'
depth, which the development sets here lack.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from rgb2cad.geometry.bop_metrics import (
    MSPD_THRESHOLDS,
    MSSD_THRESHOLDS,
    average_recall,
    mspd,
    mssd,
    symmetry_transforms,
)
from rgb2cad.pipeline.datasets import DatasetError, Instance, read_json, select_instances


def read_targets(path: Path) -> list[dict]:
    """The targets [{scene_id, im_id, obj_id, inst_count}, ...] of a BOP target list."""
    targets = read_json(path, "a BOP target list")
    try:
        return [{k: int(t[k]) for k in ("scene_id", "im_id", "obj_id", "inst_count")}
                for t in targets]
    except (TypeError, KeyError, ValueError):
        raise DatasetError(f"{path}: not a BOP target list (a JSON list of {{scene_id, "
                           "im_id, obj_id, inst_count}})") from None


def read_detections(path: Path) -> dict[tuple[int, int, int], list[dict]]:
    """(scene_id, image_id, category_id) -> that object's detections in that image, best
    score first, from the BOP default-detections format (a JSON list of {scene_id,
    image_id, category_id, score, bbox [x, y, w, h], segmentation?, time}); each keeps its
    segmentation undecoded (estimate.detections.decode_rle) and gains `box` (x0, y0, x1,
    y1)."""
    found: dict[tuple[int, int, int], list[dict]] = {}
    for d in read_json(path, "BOP detections"):
        try:
            x, y, w, h = (float(v) for v in d["bbox"])
            key = (int(d["scene_id"]), int(d["image_id"]), int(d["category_id"]))
            entry = {"score": float(d["score"]), "box": (x, y, x + w, y + h),
                     "segmentation": d.get("segmentation"), "time": float(d.get("time", 0))}
        except (TypeError, KeyError, ValueError):
            raise DatasetError(f"{path}: not BOP detections (each needs scene_id, image_id, "
                               "category_id, score and bbox [x, y, w, h])") from None
        found.setdefault(key, []).append(entry)
    for entries in found.values():
        entries.sort(key=lambda e: -e["score"])
    return found


def _target(key: dict) -> tuple[int, int, int]:
    """(scene_id, im_id, obj_id) of an instance's key: the target it belongs to."""
    return key["scene_id"], key["im_id"], key["obj_id"]


def _by_target(instances: list[Instance]) -> dict[tuple[int, int, int], list[Instance]]:
    """The annotated instances of each image and object, most visible first."""
    found: dict[tuple[int, int, int], list[Instance]] = {}
    for inst in instances:
        found.setdefault(_target(inst.key), []).append(inst)
    for group in found.values():
        group.sort(key=lambda i: -i.key.get("visib_fract", 1.0))
    return found


def _box_iou(a, b) -> float:
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    if w <= 0 or h <= 0:
        return 0.0
    area = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - w * h
    return w * h / area


def bop_requests(instances: list[Instance], targets: list[dict],
                 detections: dict | None = None) -> list[Instance]:
    """The instances to estimate for the targets (see the module's docstring). A request
    from a detection carries the annotated pose of the instance its box overlaps most (for
    the rotation tables only; the BOP scores match on their own) and, in `key`, det_score,
    det_iou (of the two boxes) and the detection's `segmentation`; one from an annotated
    box has det_score 1."""
    by_target = _by_target(instances)
    requests = []
    for t in targets:
        key = _target(t)
        gts = by_target.get(key, [])
        if not gts:
            continue  # an image the data set does not have (its photos were subsampled)
        if detections is None:
            requests += [dataclasses.replace(g, key={**g.key, "det_score": 1.0})
                         for g in gts[:t["inst_count"]]]
            continue
        for det in detections.get(key, [])[:t["inst_count"]]:
            gt = max(gts, key=lambda g: _box_iou(g.bbox, det["box"]))
            requests.append(dataclasses.replace(
                gt, bbox=det["box"], key={**gt.key, "det_score": det["score"],
                                          "det_iou": _box_iou(gt.bbox, det["box"]),
                                          "segmentation": det["segmentation"]}))
    return requests


@dataclasses.dataclass(frozen=True)
class ModelGeometry:
    """What the scores need of one object: its vertices (N, 3), diameter and symmetry
    transforms (S, 4, 4), in model units."""
    points: np.ndarray
    diameter: float
    symmetries: np.ndarray


def model_geometry(models_dir: Path, obj_ids: set[int]) -> dict[int, ModelGeometry]:
    """The objects' ModelGeometry from models_dir (obj_NNNNNN.ply and models_info.json)."""
    from rgb2cad.pipeline.meshes import load_mesh

    info = read_json(Path(models_dir) / "models_info.json", "the models' diameters")
    found = {}
    for obj_id in sorted(obj_ids):
        entry = info.get(str(obj_id))
        if entry is None or "diameter" not in entry:
            raise DatasetError(f"{models_dir / 'models_info.json'}: no diameter of object "
                               f"{obj_id}")
        points = np.asarray(load_mesh(Path(models_dir) / f"obj_{obj_id:06d}.ply").vertices,
                            dtype=np.float64)
        found[obj_id] = ModelGeometry(points, float(entry["diameter"]),
                                      symmetry_transforms(entry))
    return found


def bop_scores(rows: list, instances: list[Instance], targets: list[dict],
               geometry: dict[int, ModelGeometry], image_width: int) -> dict:
    """AR_MSSD, AR_MSPD and their mean over the targets, from one method's rows (each an
    InstanceResult of a bop_requests instance; its confidence `score`, a pose where it has
    one) against the annotated instances of each target; per object too."""
    ests: dict[tuple, list] = {}
    for r in rows:
        if r.score is not None:
            ests.setdefault(_target(r.instance.key), []).append(r)
    gts = _by_target(instances)
    groups: dict[int, dict[str, list]] = {}
    counts: dict[int, int] = {}
    for t in targets:
        key = _target(t)
        # BOP'19 (visib_gt_min -1): the target's inst_count most visible instances are the
        # ground truth that estimates may match; the target list counts those >= 10% visible.
        truth = gts.get(key, [])[:t["inst_count"]]
        if not truth:
            continue
        counts[t["obj_id"]] = counts.get(t["obj_id"], 0) + len(truth)
        found = ests.get(key, [])
        if not found:
            continue
        g = geometry[t["obj_id"]]
        scores = np.array([r.score for r in found])
        spatial = np.array([[mssd(r.cam_from_obj, i.cam_from_obj, g.points, g.symmetries)
                             for i in truth] for r in found]) / g.diameter
        projected = np.array([[mspd(r.cam_from_obj, i.cam_from_obj, i.K, g.points,
                                    g.symmetries) for i in truth] for r in found])
        projected /= image_width / 640.0
        entry = groups.setdefault(t["obj_id"], {"mssd": [], "mspd": []})
        entry["mssd"].append((spatial, scores, t["inst_count"]))
        entry["mspd"].append((projected, scores, t["inst_count"]))

    def summary(obj_ids) -> dict:
        n = sum(counts[o] for o in obj_ids)
        mssd_groups = [x for o in obj_ids for x in groups.get(o, {}).get("mssd", [])]
        mspd_groups = [x for o in obj_ids for x in groups.get(o, {}).get("mspd", [])]
        ar_mssd = average_recall(mssd_groups, MSSD_THRESHOLDS, n)
        ar_mspd = average_recall(mspd_groups, MSPD_THRESHOLDS, n)
        return {"targets": n, "ar_mssd": ar_mssd, "ar_mspd": ar_mspd,
                "ar_mean": (ar_mssd + ar_mspd) / 2}

    out = {f"obj_{o:06d}": summary([o]) for o in sorted(counts)}
    out["overall"] = summary(list(counts))
    return out


@dataclasses.dataclass
class BopProtocol:
    """A BOP data set's targets, the requests made of them and what scoring them needs."""
    targets: list[dict]  # those of the images evaluated
    requests: list[Instance]
    instances: list[Instance]  # every annotated instance of the data set
    geometry: dict[int, ModelGeometry]
    image_width: int

    @classmethod
    def load(cls, dataset_spec: str, instances: list[Instance], models: Path | None,
             config) -> BopProtocol:
        """From an EvaluateConfig's targets, detections and every (images kept in the
        order they first appear, chosen by select_instances)."""
        from rgb2cad.images import image_size

        if not dataset_spec.startswith("bop:") or models is None:
            raise DatasetError(f"--targets: {dataset_spec} is not a BOP data set (bop:DIR)")
        kept = {(i.key["scene_id"], i.key["im_id"])
                for i in select_instances(instances, 0.0, config.every)}
        targets = [t for t in read_targets(Path(config.targets))
                   if (t["scene_id"], t["im_id"]) in kept]
        detections = None if config.detections is None else read_detections(
            Path(config.detections))
        requests = bop_requests(instances, targets, detections)
        geometry = model_geometry(models, {t["obj_id"] for t in targets})
        width = image_size(instances[0].image)[0] if instances else 640
        return cls(targets, requests, instances, geometry, width)

    def scores(self, rows: list) -> dict:
        return bop_scores(rows, self.instances, self.targets, self.geometry, self.image_width)
