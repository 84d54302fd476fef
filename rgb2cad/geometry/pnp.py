"""Pose from 2D-3D correspondences: RANSAC + PnP with OpenCV, refined on the inliers."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class PnPResult:
    ok: bool
    cam_from_obj: np.ndarray  # (4, 4); identity when not ok
    inliers: np.ndarray  # (I,) indices into the correspondences
    reason: str = ""


def solve_pnp_ransac(points_obj: np.ndarray, pixels: np.ndarray, K: np.ndarray,
                     threshold_px: float, iterations: int = 2000, min_inliers: int = 6,
                     refine: bool = True, seed: int = 0,
                     local_optimisation: bool = False) -> PnPResult:
    """cam_from_obj from object points (N, 3) seen at pixels (N, 2) (OpenCV pixel centres).

    OpenCV's USAC (local optimisation, MSAC scoring; a reprojection error below threshold_px)
    then Levenberg-Marquardt on the inliers. USAC stops early on good data and gives up fast
    on bad data: 3 ms instead of 77 ms for classic RANSAC with EPnP on 150 matches of which
    30% are inliers (benchmarks/estimate.py). Fewer than min_inliers inliers is not ok.
    local_optimisation: USAC's inner local optimisation (PnP on samples of 14 inliers at each
    better model), which is most of its time on the few dozen matches of a photo's crop (8
    against 2 ms) and, before the Levenberg-Marquardt on the inliers, hardly changes a pose
    (docs/benchmarks.md).
    """
    n = len(points_obj)
    need = max(4, min_inliers)
    if n < need:
        return PnPResult(False, np.eye(4), np.zeros(0, int), f"{n} matches (need {need})")
    obj = np.ascontiguousarray(points_obj, dtype=np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
    K = np.asarray(K, dtype=np.float64)
    params = cv2.UsacParams()
    params.threshold = float(threshold_px)
    params.maxIterations = int(iterations)
    params.confidence = 0.999
    params.randomGeneratorState = int(seed)
    params.loMethod = cv2.LOCAL_OPTIM_INNER_LO if local_optimisation else cv2.LOCAL_OPTIM_NULL
    try:
        # This overload returns (ok, camera matrix, rvec, tvec, inliers).
        ok, _, rvec, tvec, inliers = cv2.solvePnPRansac(obj, img, K, None, None, None, False,
                                                     params)
    except cv2.error as exc:  # degenerate samples only (all points collinear, say)
        return PnPResult(False, np.eye(4), np.zeros(0, int), f"PnP failed ({exc.err})")
    if not ok or inliers is None or len(inliers) < min_inliers:
        count = 0 if inliers is None else len(inliers)
        return PnPResult(False, np.eye(4), np.zeros(0, int),
                         f"{count} RANSAC inliers among {n} matches (need {min_inliers})")
    inliers = inliers.ravel()
    if refine:
        rvec, tvec = cv2.solvePnPRefineLM(obj[inliers], img[inliers], K, None, rvec, tvec)
    pose = np.eye(4)
    pose[:3, :3] = cv2.Rodrigues(rvec)[0]
    pose[:3, 3] = tvec.ravel()
    return PnPResult(True, pose, inliers)
