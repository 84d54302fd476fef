"""BOP's protocol in evaluate: target lists, a detector's output (boxes, RLE masks) and the
scores, against known answers and on the real photos in ../shared."""

import json

import numpy as np
import pytest

from rgb2cad.pipeline.datasets import Instance
from rgb2cad.pipeline.estimate.detections import decode_rle
from rgb2cad.pipeline.evaluate.bop import (
    ModelGeometry,
    bop_requests,
    bop_scores,
    read_detections,
    read_targets,
)
from rgb2cad.pipeline.evaluate.run import InstanceResult

CUBE = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * 50


def _uncompressed_rle(mask: np.ndarray) -> dict:
    """COCO's uncompressed RLE: the column-major runs, starting with a run of zeros."""
    flat = mask.flatten(order="F").astype(np.int8)
    bounds = np.concatenate([[0], np.flatnonzero(np.diff(flat)) + 1, [flat.size]])
    runs = np.diff(bounds).tolist()
    return {"counts": [0, *runs] if flat[0] else runs, "size": list(mask.shape)}


def test_rle_masks_decode_from_lists_and_strings():
    from pycocotools import mask as coco_mask

    mask = np.zeros((6, 5), bool)
    mask[1:4, 2:5] = True
    # Column-major: two empty columns and a pixel (13), then 3 set, 3 clear, ...
    assert np.array_equal(decode_rle({"counts": [13, 3, 3, 3, 3, 3, 2], "size": [6, 5]}),
                          mask)
    assert _uncompressed_rle(mask)["counts"] == [13, 3, 3, 3, 3, 3, 2]
    packed = coco_mask.encode(np.asfortranarray(mask.astype(np.uint8)))
    assert np.array_equal(decode_rle({"counts": packed["counts"].decode(), "size": [6, 5]}),
                          mask)


def _instance(obj_id, t, visib=1.0, im_id=1):
    pose = np.eye(4)
    pose[:3, 3] = t
    K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    return Instance(None, f"obj_{obj_id:06d}", K, pose, (300, 220, 340, 260),
                    {"scene_id": 2, "im_id": im_id, "obj_id": obj_id, "visib_fract": visib})


def _row(inst, t, score):
    pose = np.eye(4)
    pose[:3, 3] = t
    return InstanceResult(inst, "ours", True, pose, {}, 0.1, score=score)


def test_scores_of_known_errors_with_greedy_matching_and_missing_targets():
    geometry = {1: ModelGeometry(CUBE, 100.0, np.eye(4)[None]),
                5: ModelGeometry(CUBE, 100.0, np.eye(4)[None])}
    a, b = _instance(1, (0, 0, 1000)), _instance(1, (200, 0, 1000))
    c = _instance(5, (0, 100, 1000))
    # Less visible than c: not among the inst_count = 1 instances the target may match.
    hidden = _instance(5, (0, -100, 1000), visib=0.05)
    targets = [{"scene_id": 2, "im_id": 1, "obj_id": 1, "inst_count": 2},
               {"scene_id": 2, "im_id": 1, "obj_id": 5, "inst_count": 1}]
    # Object 1: one estimate exact on a, one 32 mm (0.32 diameters) from b; object 5: none.
    rows = [_row(a, (0, 0, 1000), 0.9), _row(b, (232, 0, 1000), 0.5),
            _row(c, (0, -100, 1000), 0.7)]  # on the hidden instance: no match
    scores = bop_scores(rows, [a, b, c, hidden], targets, geometry, image_width=640)
    # MSSD: a is right at every threshold, b from 0.35 on (4 of the 10): (10 + 4) / 20.
    assert scores["obj_000001"]["ar_mssd"] == pytest.approx(0.7)
    assert scores["obj_000005"] == {"targets": 1, "ar_mssd": 0.0, "ar_mspd": 0.0,
                                    "ar_mean": 0.0}
    assert scores["overall"]["targets"] == 3
    assert scores["overall"]["ar_mssd"] == pytest.approx(14 / 30)
    # MSPD: 32 mm through f = 600 at the cube's near face, 950 mm, is 20.2 px: right from
    # 25 px on (6 of 10 thresholds).
    assert scores["obj_000001"]["ar_mspd"] == pytest.approx((10 + 6) / 20)
    # Twice the image's width doubles the thresholds in pixels: right from 15 (8 of 10).
    wide = bop_scores(rows, [a, b, c], targets, geometry, image_width=1280)
    assert wide["obj_000001"]["ar_mspd"] == pytest.approx((10 + 8) / 20)


def test_requests_take_each_targets_best_detections_or_its_most_visible_instances(tmp_path):
    a, b = _instance(1, (0, 0, 1000), 0.9), _instance(1, (200, 0, 1000), 0.4)
    b.bbox = (400, 220, 440, 260)
    targets_file = tmp_path / "targets.json"
    targets_file.write_text(json.dumps([{"scene_id": 2, "im_id": 1, "obj_id": 1,
                                         "inst_count": 1}]))
    targets = read_targets(targets_file)
    assert [r.bbox for r in bop_requests([b, a], targets)] == [a.bbox]  # the most visible
    detections_file = tmp_path / "detections.json"
    mask = np.zeros((480, 640), bool)
    mask[222:258, 402:438] = True
    detections_file.write_text(json.dumps([
        {"scene_id": 2, "image_id": 1, "category_id": 1, "score": 0.3,
         "bbox": [300, 220, 40, 40], "time": 0.1},
        {"scene_id": 2, "image_id": 1, "category_id": 1, "score": 0.8,
         "bbox": [401, 221, 38, 38], "segmentation": _uncompressed_rle(mask), "time": 0.1}]))
    detections = read_detections(detections_file)
    (request,) = bop_requests([a, b], targets, detections)
    assert request.bbox == (401, 221, 439, 259) and request.key["det_score"] == 0.8
    assert request.cam_from_obj is b.cam_from_obj  # the instance its box overlaps
    assert np.array_equal(decode_rle(request.key["segmentation"]), mask)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"scene_id": 2}]))
    with pytest.raises(ValueError, match="bad.json: not BOP detections"):
        read_detections(bad)


def test_the_real_detections_and_targets_of_lmo_dev_read(shared_dir):
    from rgb2cad.pipeline.datasets import load_bop

    root = shared_dir / "data" / "real" / "lmo-dev"
    targets = read_targets(root / "test_targets_bop19.json")
    assert len(targets) == 367 or sum(t["inst_count"] for t in targets) == 367
    detections = read_detections(root / "detections" / "cosypose-maskrcnn-pbr_lmo-dev.json")
    assert sum(len(v) for v in detections.values()) == 1157
    first = next(iter(detections.values()))[0]
    mask = decode_rle(first["segmentation"])
    ys, xs = np.nonzero(mask)
    x0, y0, x1, y1 = first["box"]
    assert mask.shape == (480, 640) and abs(xs.min() - x0) < 3 and abs(ys.max() - y1) < 3
    instances, _ = load_bop(root)
    requests = bop_requests(instances, targets, detections)
    assert 300 < len(requests) <= 367  # a target without a detection of its object has none
