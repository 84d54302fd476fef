"""The paper's pose metrics (section 4): geodesic rotation error and per-angle accuracy, and
beside them the error up to the object's symmetries (BOP's models_info.json)."""

from __future__ import annotations

import numpy as np

from rgb2cad.geometry.viewpoint import angles_from_rotation, geodesic_distance

THRESHOLD = np.pi / 6


def angle_difference(a: float, b: float) -> float:
    """min(2 pi - |a - b|, |a - b|) for angles in radians, wrapped to [0, pi]."""
    d = abs(a - b) % (2 * np.pi)
    return float(min(d, 2 * np.pi - d))


def symmetry_rotations(discrete: list | None = None, continuous: list | None = None,
                       steps: int = 36) -> np.ndarray:
    """(S, 3, 3) the rotations (object frame) under which a model looks the same, identity
    first: BOP's `symmetries_discrete` (4x4 row-major, 16 numbers each; their translation
    does not change a rotation error) and `symmetries_continuous` ({axis, offset}), the
    latter sampled every 360 / steps degrees."""
    rotations = [np.eye(3)]
    rotations += [np.asarray(m, dtype=np.float64).reshape(4, 4)[:3, :3] for m in discrete or []]
    for sym in continuous or []:
        axis = np.asarray(sym["axis"], dtype=np.float64)
        axis = axis / np.linalg.norm(axis)
        cross = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]],
                          [-axis[1], axis[0], 0]])
        for angle in 2 * np.pi * np.arange(1, steps) / steps:  # Rodrigues' formula
            rotations.append(np.eye(3) + np.sin(angle) * cross
                             + (1 - np.cos(angle)) * cross @ cross)
    return np.stack(rotations)


def pose_errors(rot_est: np.ndarray, rot_gt: np.ndarray, up_axis: str = "z",
                symmetries: np.ndarray | None = None) -> dict:
    """Errors (radians) of an estimated rotation (3, 3) against the ground truth (3, 3):
    geodesic, and azimuth, elevation, in-plane (docs/conventions.md); and geodesic_sym, the
    smallest geodesic error over the ground truth turned by each of the model's symmetries
    (S, 3, 3) (symmetry_rotations; the plain error where there are none)."""
    est = angles_from_rotation(rot_est, up_axis)
    gt = angles_from_rotation(rot_gt, up_axis)
    geodesic = geodesic_distance(rot_est, rot_gt)
    sym = geodesic if symmetries is None else min(
        geodesic_distance(rot_est, rot_gt @ s) for s in symmetries)
    return {"geodesic": geodesic, "geodesic_sym": float(min(sym, geodesic)),
            "azimuth": angle_difference(est[0], gt[0]),
            "elevation": angle_difference(est[1], gt[1]),
            "inplane": angle_difference(est[2], gt[2])}


def summarize(errors: list[dict], threshold: float = THRESHOLD) -> dict:
    """Az., El., Pl. accuracy at the threshold, Acc_pi/6 and MedErr (radians) of a list of
    `pose_errors`; a failed estimate counts as an error of pi."""
    if not errors:
        return {"n": 0}
    arr = {k: np.array([e.get(k, e["geodesic"]) for e in errors])
           for k in ("geodesic", "geodesic_sym", "azimuth", "elevation", "inplane")}
    # Translation errors where the estimates have them (translation_errors), failures left
    # out: None where none has.
    shift = [e["translation"] for e in errors if "translation" in e]
    depth = [e["depth_rel"] for e in errors if "depth_rel" in e]
    return {"n": len(errors),
            "med_t_err": float(np.median(shift)) if shift else None,
            "med_depth_err": float(np.median(depth)) if depth else None,
            "az_acc": float((arr["azimuth"] < threshold).mean()),
            "el_acc": float((arr["elevation"] < threshold).mean()),
            "pl_acc": float((arr["inplane"] < threshold).mean()),
            "acc_pi6": float((arr["geodesic"] < threshold).mean()),
            "med_err": float(np.median(arr["geodesic"])),
            "acc_pi6_sym": float((arr["geodesic_sym"] < threshold).mean()),
            "med_err_sym": float(np.median(arr["geodesic_sym"]))}


def translation_errors(t_est: np.ndarray, t_gt: np.ndarray) -> dict:
    """The distance (model units) between an estimated translation (3,) and the ground
    truth's, and the depth's error relative to the true depth."""
    return {"translation": float(np.linalg.norm(np.asarray(t_est) - t_gt)),
            "depth_rel": float(abs(t_est[2] - t_gt[2]) / max(abs(t_gt[2]), 1e-12))}


FAILED = {"geodesic": np.pi, "geodesic_sym": np.pi, "azimuth": np.pi, "elevation": np.pi,
          "inplane": np.pi}
