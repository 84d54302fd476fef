"""Writing a batch of estimates as JSON or HDF5 (docs/formats.md)."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from rgb2cad.cache.atomic import atomic_path, write_text_atomic


def public(record: dict) -> dict:
    """The JSON-ready part of an estimate record (drops keys starting with '_')."""
    return {k: v for k, v in record.items() if not k.startswith("_")}


def write_results(path: Path, records: list[dict]) -> None:
    """`.json`: a list of records; `.h5`: one row per image (docs/formats.md)."""
    path = Path(path)
    records = [public(r) for r in records]
    if path.suffix == ".json":
        write_text_atomic(path, json.dumps(records, indent=1) + "\n")
        return
    if path.suffix not in (".h5", ".hdf5"):
        raise ValueError(f"{path}: results go to .json or .h5")
    n = len(records)
    nan_pose = np.full((3, 3), np.nan)
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        text = h5py.string_dtype()
        f.create_dataset("image", data=[r["image"] for r in records], dtype=text)
        f.create_dataset("object_id", data=[r.get("object_id") or "" for r in records],
                         dtype=text)
        f.create_dataset("ok", data=np.array([bool(r.get("ok")) for r in records]))
        f.create_dataset("R", data=np.array([r.get("R", nan_pose) for r in records]).reshape(
            n, 3, 3))
        f.create_dataset("t", data=np.array([r.get("t", [np.nan] * 3) for r in records])
                         .reshape(n, 3))
        for key in ("azimuth", "elevation", "inplane"):
            f.create_dataset(key, data=np.array([r.get(key, np.nan) for r in records],
                                                dtype=np.float64))
        f.create_dataset("inliers", data=np.array([r.get("inliers", 0) for r in records]))
        f.create_dataset("fit", data=np.array([r.get("fit", np.nan) for r in records],
                                              dtype=np.float64))
        f.create_dataset("reason", data=[r.get("reason", "") for r in records], dtype=text)
        f.create_dataset("located_bbox", data=np.array(
            [r.get("located_bbox", [np.nan] * 4) for r in records], dtype=np.float64)
            .reshape(n, 4))
