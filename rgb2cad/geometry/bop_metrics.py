"""The BOP Challenge's pose errors and recalls (Hodan et al., BOP Challenge 2019 methodology).

MSSD, the Maximum Symmetry-aware Surface Distance, is the largest distance between a model
vertex placed by the estimate and by the ground truth, the smallest over the model's
symmetries; MSPD, the Maximum Symmetry-aware Projection Distance, is the same between their
projections, in pixels. A target is correct at a threshold when an estimate matched to it
(greedily, estimates in order of decreasing score) has an error below the threshold: MSSD at
0.05, 0.10, ..., 0.50 of the object's diameter, MSPD at 5, 10, ..., 50 px times the image
width / 640. Each metric's recall is averaged over its ten thresholds (AR_MSSD, AR_MSPD).
"""

from __future__ import annotations

import math

import numpy as np

MSSD_THRESHOLDS = tuple(0.05 * k for k in range(1, 11))  # of the diameter
MSPD_THRESHOLDS = tuple(5.0 * k for k in range(1, 11))  # px at 640 px width
MAX_SYM_STEP = 0.01  # the fraction of the diameter a continuous symmetry's samples are apart


def symmetry_transforms(info: dict, max_step: float = MAX_SYM_STEP) -> np.ndarray:
    """(S, 4, 4) the transforms (object frame, model units) under which a model looks the
    same, identity first, from its models_info.json entry: `symmetries_discrete` (4x4
    row-major) and `symmetries_continuous` ({axis, offset}) sampled in ceil(pi / max_step)
    turns (the farthest vertex moves at most max_step of the diameter between two), every
    continuous turn composed with every discrete transform."""
    discrete = [np.eye(4)] + [np.asarray(m, dtype=np.float64).reshape(4, 4)
                              for m in info.get("symmetries_discrete", [])]
    turns = []
    for sym in info.get("symmetries_continuous", []):
        axis = np.asarray(sym["axis"], dtype=np.float64)
        axis = axis / np.linalg.norm(axis)
        offset = np.asarray(sym.get("offset", [0, 0, 0]), dtype=np.float64)
        count = int(math.ceil(math.pi / max_step))
        cross = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]],
                          [-axis[1], axis[0], 0]])
        for angle in 2 * np.pi * np.arange(count) / count:
            turn = np.eye(4)
            turn[:3, :3] = (np.eye(3) + np.sin(angle) * cross
                            + (1 - np.cos(angle)) * cross @ cross)
            turn[:3, 3] = offset - turn[:3, :3] @ offset  # about the axis through offset
            turns.append(turn)
    if not turns:
        return np.stack(discrete)
    return np.stack([turn @ d for d in discrete for turn in turns])


def _placed(cam_from_obj: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ cam_from_obj[:3, :3].T + cam_from_obj[:3, 3]


def mssd(est: np.ndarray, gt: np.ndarray, points: np.ndarray,
         symmetries: np.ndarray | None = None) -> float:
    """MSSD (model units) of the estimated cam_from_obj est (4, 4) against gt (4, 4) over
    the model's vertices points (N, 3), the smallest over symmetries (S, 4, 4)."""
    placed = _placed(est, points)
    best = np.inf
    for sym in np.eye(4)[None] if symmetries is None else symmetries:
        distance = np.linalg.norm(placed - _placed(gt @ sym, points), axis=1).max()
        best = min(best, float(distance))
    return best


def mspd(est: np.ndarray, gt: np.ndarray, K: np.ndarray, points: np.ndarray,
         symmetries: np.ndarray | None = None) -> float:
    """MSPD (pixels) of est (4, 4) against gt (4, 4) through intrinsics K (3, 3) over the
    vertices points (N, 3), the smallest over symmetries (S, 4, 4)."""
    def project(pose):
        p = _placed(pose, points) @ K.T
        return p[:, :2] / p[:, 2:3]

    projected = project(est)
    best = np.inf
    for sym in np.eye(4)[None] if symmetries is None else symmetries:
        distance = np.linalg.norm(projected - project(gt @ sym), axis=1).max()
        best = min(best, float(distance))
    return best


def matched_count(errors: np.ndarray, scores: np.ndarray, threshold: float,
                  max_estimates: int) -> int:
    """How many ground-truth poses are matched below threshold by the estimates of one
    object in one image: errors (E, G) of each estimate against each ground truth, scores
    (E,); the max_estimates best-scoring estimates, in order of decreasing score, each take
    the unmatched ground truth of least error below the threshold (BOP's greedy matching)."""
    order = np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")[:max_estimates]
    taken = np.zeros(errors.shape[1], dtype=bool)
    for e in order:
        row = np.where(taken, np.inf, errors[e])
        g = int(np.argmin(row)) if row.size else -1
        if g >= 0 and row[g] < threshold:
            taken[g] = True
    return int(taken.sum())


def average_recall(groups: list[tuple[np.ndarray, np.ndarray, int]],
                   thresholds: tuple[float, ...] | np.ndarray, targets: int) -> float:
    """The recall averaged over thresholds: groups are (errors (E, G), scores (E,), the
    number of estimates to consider) of each image and object, errors already divided by
    what the thresholds are relative to; targets the number of ground-truth poses to find
    (those the groups do not reach count as missed)."""
    if targets == 0:
        return 0.0
    recalls = [sum(matched_count(errors, scores, t, n) for errors, scores, n in groups)
               / targets for t in thresholds]
    return float(np.mean(recalls))
