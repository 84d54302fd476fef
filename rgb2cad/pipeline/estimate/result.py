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
    # How far the photo's evidence for the pose rises above chance, 0..1 (scoring.presence;
    # what --min-score tests); None where it was not measured (a depth map, no verify).
    evidence: float | None = None
    # With a detector's output (estimate --detections): which of the photo's detections,
    # best score first, and its score.
    detection: int | None = None
    detection_score: float | None = None

    @property
    def key(self) -> str:
        """What a batch knows this result by: the image, and the detection where there is
        one (estimate_key)."""
        return estimate_key(self.image or "", self.detection)

    @classmethod
    def failure(cls, image: str, reason: str) -> PoseResult:
        """An input that could not be estimated at all (unreadable, no intrinsics)."""
        return cls(None, False, reason=reason, image=image)

    def to_json(self) -> dict:
        """The JSON-ready record (docs/formats.md)."""
        record = {} if self.image is None else {"image": self.image}
        if self.detection is not None:
            record.update(detection=self.detection, detection_score=self.detection_score)
        if self.object_id is None:
            return {**record, "ok": self.ok, "reason": self.reason}
        record.update({
            "object_id": self.object_id, "ok": self.ok,
            "R": self.cam_from_obj[:3, :3].tolist(), "t": self.cam_from_obj[:3, 3].tolist(),
            "azimuth": self.azimuth, "elevation": self.elevation, "inplane": self.inplane,
            "inliers": self.inliers, "matches": self.matches, "fit": self.fit,
            "evidence": self.evidence, "seconds": self.seconds})
        if self.located_bbox is not None:
            record["located_bbox"] = [round(v, 1) for v in self.located_bbox]
        if not self.ok:
            record["reason"] = self.reason
        if self.runner_up is not None:
            record["runner_up"] = self.runner_up
        return record


RESULT_SUFFIXES = (".json", ".h5", ".hdf5")


def estimate_key(image: str, detection: int | None) -> str:
    """`image`, or `image#detection` for the estimate of one of the image's detections."""
    return image if detection is None or detection < 0 else f"{image}#{detection}"


def record_key(record: dict) -> str:
    """estimate_key of a record (PoseResult.to_json)."""
    return estimate_key(record.get("image") or "", record.get("detection"))


def check_results_path(path: Path) -> None:
    """ValueError unless `path` names a .json or .h5 results file."""
    if Path(path).suffix not in RESULT_SUFFIXES:
        raise ValueError(f"{path}: results go to .json or .h5")


def write_results(path: Path, results: list[PoseResult]) -> None:
    """`.json`: a list of records; `.h5`: one row per image (docs/formats.md)."""
    write_records(path, [r.to_json() for r in results])


def journal_path(path: Path) -> Path:
    """Where a batch writing its results to `path` notes each one as it comes."""
    path = Path(path)
    return path.with_name(path.name + ".partial.jsonl")


def append_journal(path: Path, record: dict) -> None:
    """Add one record to the journal of the results file `path`, on disk before returning:
    a batch killed after it resumes with it."""
    import os

    with open(journal_path(path), "a") as f:
        f.write(json.dumps(record) + "\n")
        f.flush()
        os.fsync(f.fileno())


def read_finished(path: Path) -> dict[str, dict]:
    """{record_key: record} of the results file `path` (a finished batch's) and of its
    journal (a killed one's); a line cut by the kill ends the journal. Where an image (or
    detection) is in both, the journal's is the later."""
    path = Path(path)
    found: dict[str, dict] = {}
    if path.is_file():
        found.update((record_key(r), r) for r in _read_records(path) if r.get("image"))
    journal = journal_path(path)
    if journal.is_file():
        for line in journal.read_text().splitlines():
            try:
                record = json.loads(line)
            except ValueError:
                break
            if record.get("image"):
                found[record_key(record)] = record
    return found


def _read_records(path: Path) -> list[dict]:
    """The records of a results file that write_records wrote (.json only: an .h5's rows
    hold less than the records, and are read back as far as they go)."""
    if path.suffix == ".json":
        try:
            records = json.loads(path.read_text())
        except ValueError:
            raise ValueError(f"{path}: not a results file of rgb2cad estimate; give another "
                             "--out") from None
        return records if isinstance(records, list) else []
    with h5py.File(path, "r") as f:
        if "image" not in f:
            raise ValueError(f"{path}: not a results file of rgb2cad estimate; give another "
                             "--out")
        rows = []
        for k in range(len(f["image"])):
            row = {"image": f["image"][k].decode(), "ok": bool(f["ok"][k]),
                   "reason": f["reason"][k].decode()}
            if "detection" in f and f["detection"][k] >= 0:
                row.update(detection=int(f["detection"][k]),
                           detection_score=float(f["detection_score"][k]))
            object_id = f["object_id"][k].decode()
            if object_id:
                row.update({"object_id": object_id, "R": f["R"][k].tolist(),
                            "t": f["t"][k].tolist(), "inliers": int(f["inliers"][k]),
                            "fit": float(f["fit"][k]), "evidence": _finite_or_none(
                                f["evidence"][k] if "evidence" in f else np.nan),
                            **{a: float(f[a][k]) for a in ("azimuth", "elevation", "inplane")}})
                if np.isfinite(f["located_bbox"][k]).all():
                    row["located_bbox"] = f["located_bbox"][k].tolist()
            rows.append(row)
        return rows


def _finite_or_none(value) -> float | None:
    value = float(value)
    return value if np.isfinite(value) else None


def write_records(path: Path, records: list[dict]) -> None:
    """Write estimate records (PoseResult.to_json) as .json or .h5 (docs/formats.md)."""
    path = Path(path)
    check_results_path(path)
    if path.suffix == ".json":
        write_text_atomic(path, json.dumps(records, indent=1) + "\n")
        return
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
        f.create_dataset("evidence", data=np.array(
            [np.nan if r.get("evidence") is None else r["evidence"] for r in records],
            dtype=np.float64))
        f.create_dataset("reason", data=[r.get("reason", "") for r in records], dtype=text)
        f.create_dataset("detection", data=np.array(
            [-1 if r.get("detection") is None else r["detection"] for r in records],
            dtype=np.int64))
        f.create_dataset("detection_score", data=np.array(
            [np.nan if r.get("detection_score") is None else r["detection_score"]
             for r in records], dtype=np.float64))
        f.create_dataset("located_bbox", data=np.array(
            [r.get("located_bbox", [np.nan] * 4) for r in records], dtype=np.float64)
            .reshape(n, 4))
