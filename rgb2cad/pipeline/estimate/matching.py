"""Matching photo keypoints to a descriptor repository."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from rgb2cad.cache.repository import ObjectRepository
from rgb2cad.pipeline.estimate.config import MatchConfig
from rgb2cad.pipeline.estimate.features import PhotoFeatures


def match_descriptors(query: np.ndarray, repo: np.ndarray, repo_xyz: np.ndarray,
                      size: float, ratio: float = 1.0, separation: float = 0.1,
                      repo_view: np.ndarray | None = None, vote_views: int = 0,
                      sim: np.ndarray | None = None, view_order: np.ndarray | None = None):
    """Nearest repository descriptor of each query descriptor.

    - View voting (vote_views > 0, needs repo_view): every query keypoint votes for the view
      of its nearest repository keypoint; matching is then restricted to the keypoints of the
      vote_views most voted views. Points on the far side of the object, which the photo
      cannot show, stop producing matches.
    - A 3D-aware ratio test (ratio < 1): the repository holds one surface point seen from
      several views, so the runner-up is the best match whose 3D point lies more than
      separation x size from the best's.

    Args:
        query: (Q, D) and repo: (M, D) unit descriptors; repo_xyz: (M, 3); size: object size;
        repo_view: (M,) view index of each repository keypoint; sim: (Q, M) query @ repo.T
        and view_order: voted_views(sim, repo_view), when the caller has them already.
    Returns:
        (query_index (K,), repo_index (K,), similarity (K,)) of the accepted matches.
    """
    if len(query) == 0 or len(repo) == 0:
        empty = np.zeros(0, dtype=int)
        return empty, empty, np.zeros(0)
    sim = query @ repo.T if sim is None else sim  # (Q, M) cosine similarity
    if vote_views > 0 and repo_view is not None:
        order = voted_views(sim, repo_view) if view_order is None else view_order
        keep_views = order[:vote_views]
        sim = np.where(np.isin(repo_view, keep_views)[None, :], sim, -np.inf)
    best = sim.argmax(axis=1)
    best_sim = sim[np.arange(len(query)), best]
    q = np.arange(len(query))
    if ratio < 1.0:
        far = np.linalg.norm(repo_xyz[best][:, None, :] - repo_xyz[None, :, :], axis=-1) \
            > separation * size
        second_sim = np.where(far, sim, -np.inf).max(axis=1)
        d1 = np.sqrt(np.clip(2.0 - 2.0 * best_sim, 0.0, None))
        d2 = np.sqrt(np.clip(2.0 - 2.0 * second_sim, 0.0, None))
        q = np.flatnonzero(d1 < ratio * d2)
    return q, best[q], best_sim[q]


def voted_views(sim: np.ndarray, repo_view: np.ndarray) -> np.ndarray:
    """Repository views, most voted first: each query keypoint votes for the view of its most
    similar repository keypoint. sim: (Q, M) similarities; repo_view: (M,) view indices.
    Returns the view indices (V,), ties in index order."""
    votes = np.bincount(repo_view[sim.argmax(axis=1)], minlength=int(repo_view.max()) + 1)
    return np.argsort(-votes, kind="stable")


@dataclass
class Matches:
    """A photo's keypoints matched to one object's repository (match_object)."""

    repo: ObjectRepository
    q: np.ndarray  # (M,) indices into the photo's keypoints
    r: np.ndarray  # (M,) indices into the repository's keypoints
    score: float  # the sum of the matches' similarities: ranks objects before any PnP
    views: np.ndarray  # (V,) repository views, most voted first
    seconds: float


def match_object(features: PhotoFeatures, repo: ObjectRepository,
                 config: MatchConfig) -> Matches:
    """Matches of a photo's keypoints to the keypoints of one object's most voted views."""
    t0 = time.perf_counter()
    sim_all = features.descriptors @ repo.descriptors.T
    views = voted_views(sim_all, repo.view) if sim_all.size else np.zeros(0, int)
    q, r, sim = match_descriptors(features.descriptors, repo.descriptors, repo.xyz, repo.size,
                                  config.ratio, repo_view=repo.view,
                                  vote_views=config.vote_views, sim=sim_all, view_order=views)
    return Matches(repo, q, r, float(sim.sum()), views, time.perf_counter() - t0)


def view_hypotheses(features: PhotoFeatures, matched: Matches,
                    config: MatchConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """(query, repository) index arrays of the matches to each of the view_hypotheses most
    voted repository views alone."""
    repo = matched.repo
    if config.view_hypotheses <= 0 or len(features.descriptors) == 0:
        return []
    hypotheses = []
    for v in matched.views[:config.view_hypotheses]:
        sel = np.flatnonzero(repo.view == v)
        q, r, _ = match_descriptors(features.descriptors, repo.descriptors[sel], repo.xyz[sel],
                                    repo.size, config.ratio)
        hypotheses.append((q, sel[r]))
    return hypotheses
