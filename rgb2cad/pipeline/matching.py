"""Matching photo keypoints to a descriptor repository."""

from __future__ import annotations

import numpy as np


def match_descriptors(query: np.ndarray, repo: np.ndarray, repo_xyz: np.ndarray,
                      size: float, ratio: float = 0.95, separation: float = 0.1):
    """Nearest repository descriptor of each query descriptor, with a 3D-aware ratio test.

    The repository holds the same surface point seen from several views; a plain ratio test
    would reject a match because its runner-up is the same point. Here the runner-up is the
    best match whose 3D point lies more than separation x size away from the best's.

    Args:
        query: (Q, D) and repo: (M, D) unit descriptors; repo_xyz: (M, 3); size: object size.
    Returns:
        (query_index (K,), repo_index (K,), distance (K,)) of the accepted matches.
    """
    if len(query) == 0 or len(repo) == 0:
        empty = np.zeros(0, dtype=int)
        return empty, empty, np.zeros(0)
    sim = query @ repo.T  # (Q, M) cosine similarity
    best = sim.argmax(axis=1)
    best_sim = sim[np.arange(len(query)), best]
    far = np.linalg.norm(repo_xyz[best][:, None, :] - repo_xyz[None, :, :], axis=-1) \
        > separation * size
    second_sim = np.where(far, sim, -np.inf).max(axis=1)
    d1 = np.sqrt(np.clip(2.0 - 2.0 * best_sim, 0.0, None))
    d2 = np.sqrt(np.clip(2.0 - 2.0 * second_sim, 0.0, None))
    keep = d1 < ratio * d2
    q = np.flatnonzero(keep)
    return q, best[q], d1[q]
