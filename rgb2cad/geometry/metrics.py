"""The paper's pose metrics (section 4): geodesic rotation error and per-angle accuracy."""

from __future__ import annotations

import numpy as np

from rgb2cad.geometry.viewpoint import angles_from_rotation, geodesic_distance

THRESHOLD = np.pi / 6


def angle_difference(a: float, b: float) -> float:
    """min(2 pi - |a - b|, |a - b|) for angles in radians, wrapped to [0, pi]."""
    d = abs(a - b) % (2 * np.pi)
    return float(min(d, 2 * np.pi - d))


def pose_errors(rot_est: np.ndarray, rot_gt: np.ndarray, up_axis: str = "z") -> dict:
    """Errors (radians) of an estimated rotation (3, 3) against the ground truth (3, 3):
    geodesic, and azimuth, elevation, in-plane (docs/conventions.md)."""
    est = angles_from_rotation(rot_est, up_axis)
    gt = angles_from_rotation(rot_gt, up_axis)
    return {"geodesic": geodesic_distance(rot_est, rot_gt),
            "azimuth": angle_difference(est[0], gt[0]),
            "elevation": angle_difference(est[1], gt[1]),
            "inplane": angle_difference(est[2], gt[2])}


def summarize(errors: list[dict], threshold: float = THRESHOLD) -> dict:
    """Az., El., Pl. accuracy at the threshold, Acc_pi/6 and MedErr (radians) of a list of
    `pose_errors`; a failed estimate counts as an error of pi."""
    if not errors:
        return {"n": 0}
    arr = {k: np.array([e[k] for e in errors]) for k in ("geodesic", "azimuth", "elevation",
                                                          "inplane")}
    return {"n": len(errors),
            "az_acc": float((arr["azimuth"] < threshold).mean()),
            "el_acc": float((arr["elevation"] < threshold).mean()),
            "pl_acc": float((arr["inplane"] < threshold).mean()),
            "acc_pi6": float((arr["geodesic"] < threshold).mean()),
            "med_err": float(np.median(arr["geodesic"]))}


FAILED = {"geodesic": np.pi, "azimuth": np.pi, "elevation": np.pi, "inplane": np.pi}
