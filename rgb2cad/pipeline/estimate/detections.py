"""A detector's output for `estimate`: boxes, masks and scores of the objects in plain photos.

The per-image equivalent of the BOP default-detections format (docs/formats.md): a JSON
list of `{image, bbox: [x, y, width, height], score?, segmentation?, object_id?}`, `image`
the photo's path as given to estimate or its file name, `segmentation` a COCO run-length
encoding, `object_id` the repository's id of the object (else every object is tried).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rgb2cad.images import InputError


def decode_rle(segmentation: dict) -> np.ndarray:
    """(H, W) bool of a COCO run-length encoding {counts, size [H, W]}: counts as a list
    (uncompressed, column-major) or a compressed string, as detectors write them."""
    from pycocotools import mask as coco_mask

    height, width = (int(v) for v in segmentation["size"])
    counts = segmentation["counts"]
    if isinstance(counts, list):
        rle = coco_mask.frPyObjects({"counts": counts, "size": [height, width]}, height, width)
    else:
        rle = {"counts": counts.encode() if isinstance(counts, str) else counts,
               "size": [height, width]}
    return coco_mask.decode(rle).astype(bool)


@dataclass(frozen=True)
class Detection:
    """One detected object in one photo."""

    box: tuple[float, float, float, float]  # x0, y0, x1, y1 in pixels
    score: float = 1.0
    segmentation: dict | None = None  # COCO RLE, decoded by mask()
    object_id: str | None = None

    def mask(self) -> np.ndarray | None:
        """(H, W) bool, or None for a box alone."""
        return None if self.segmentation is None else decode_rle(self.segmentation)


def read_photo_detections(path: Path) -> dict[str, list[Detection]]:
    """{image as written: its detections, best score first}; InputError naming the file and
    the form expected where it is not such a list."""
    try:
        entries = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: missing (--detections)") from None
    except ValueError as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    found: dict[str, list[Detection]] = {}
    try:
        for d in entries:
            x, y, w, h = (float(v) for v in d["bbox"])
            detection = Detection((x, y, x + w, y + h), float(d.get("score", 1.0)),
                                  d.get("segmentation"), d.get("object_id"))
            found.setdefault(str(d["image"]), []).append(detection)
    except (TypeError, KeyError, ValueError):
        raise InputError(f"{path}: not detections (a JSON list of {{image, bbox: [x, y, "
                         "width, height], score?, segmentation?, object_id?}})") from None
    for detections in found.values():
        detections.sort(key=lambda d: -d.score)
    return found


def detections_of(image: Path, table: dict[str, list[Detection]]) -> list[Detection]:
    """The detections of one photo, listed by its path as given or by its file name, best
    score first."""
    found = table.get(str(image), [])
    if Path(image).name != str(image):
        found = found + table.get(Path(image).name, [])
    return sorted(found, key=lambda d: -d.score)
