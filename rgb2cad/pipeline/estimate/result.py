"""Estimation's typed results, and writing a batch of them as JSON or HDF5 (docs/formats.md)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from rgb2cad.cache.atomic import atomic_path, write_text_atomic


@dataclass
class ObjectPose:
    """One object's pose in a photo, as solve_hypotheses finds it."""

    object_id: str
    ok: bool
    cam_from_obj: np.ndarray  # (4, 4); identity where not ok
    inliers: int
    matches: int
    fit: float  # how well the pose fits the photo, 0..1 (1 without verify)
    score: float  # what ranks objects: the fit with verify, else the inliers
    reason: str  # why not ok; "" where ok
    inlier_pixels: np.ndarray  # (I, 2) the inlier keypoints, image pixels (overlays)
    seconds_matching: float = 0.0
    seconds_pnp: float = 0.0


@dataclass
class PoseResult:
    """The answer for one photo: the best-matching object's pose (OpenCV camera, the CAD
    file's frame and units), its angles (radians, docs/conventions.md) and diagnostics.
    `to_json` gives the record that `estimate` prints and `--out` writes."""

    object_id: str | None
    ok: bool
    cam_from_obj: np.ndarray = field(default_factory=lambda: np.eye(4))  # (4, 4)
    azimuth: float = float("nan")
    elevation: float = float("nan")
    inplane: float = float("nan")
    inliers: int = 0
    matches: int = 0
    fit: float = 0.0
    seconds: dict = field(default_factory=dict)  # network, matching, pnp
    reason: str = ""  # why not ok
    runner_up: dict | None = None  # {object_id, inliers} in a catalogue
    located_bbox: tuple | None = None  # (x0, y0, x1, y1) where the box was located
    inlier_pixels: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (I, 2)
    image: str | None = None  # the photo's path, in a batch

    @classmethod
    def failure(cls, image: str, reason: str) -> PoseResult:
        """An input that could not be estimated at all (unreadable, no intrinsics)."""
        return cls(None, False, reason=reason, image=image)

    def to_json(self) -> dict:
        """The JSON-ready record (docs/formats.md)."""
        record = {} if self.image is None else {"image": self.image}
        if self.object_id is None:
            return {**record, "ok": self.ok, "reason": self.reason}
        record.update({
            "object_id": self.object_id, "ok": self.ok,
            "R": self.cam_from_obj[:3, :3].tolist(), "t": self.cam_from_obj[:3, 3].tolist(),
            "azimuth": self.azimuth, "elevation": self.elevation, "inplane": self.inplane,
            "inliers": self.inliers, "matches": self.matches, "fit": self.fit,
            "seconds": self.seconds})
        if self.located_bbox is not None:
            record["located_bbox"] = [round(v, 1) for v in self.located_bbox]
        if not self.ok:
            record["reason"] = self.reason
        if self.runner_up is not None:
            record["runner_up"] = self.runner_up
        return record


def write_results(path: Path, results: list[PoseResult]) -> None:
    """`.json`: a list of records; `.h5`: one row per image (docs/formats.md)."""
    path = Path(path)
    records = [r.to_json() for r in results]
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
