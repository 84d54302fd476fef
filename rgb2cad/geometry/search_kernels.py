"""The pattern search of geometry.pose_search as compiled loops (numba): its moves, its rule
for which move to score next, and the whole search of the two compiled scores (the edge
search's, the fit's) in one call each. A search scores some sixty poses; from Python each
cost some 100 us besides the score (the move, and the type checks of a call with 40
arguments), held the interpreter's lock, and so kept two searches from running at once.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit

from rgb2cad.geometry.raster_kernels import block_means_in_box, silhouette_box_of
from rgb2cad.geometry.score_kernels import descriptor_score, edge_pose_score, silhouette_scores

_SLOTS = 12  # (move, sign): move 0..5 each way, slot = 2 move + (0 for +, 1 for -)


@njit(cache=True, nogil=True)
def moved_pose(cam_from_obj: np.ndarray, centre_obj: np.ndarray, move: int, angle: float,
               shift: float) -> np.ndarray:
    """geometry.pose_search.moved_pose (which documents the moves) of a pose (4, 4) and the
    object point centre_obj (3,)."""
    out = cam_from_obj.copy()
    centre = np.empty(3)
    for r in range(3):
        centre[r] = (cam_from_obj[r, 0] * centre_obj[0] + cam_from_obj[r, 1] * centre_obj[1]
                     + cam_from_obj[r, 2] * centre_obj[2] + cam_from_obj[r, 3])
    if move < 3:
        # The turn about camera axis `move`: identity on that axis, a plane turn on the others.
        turn = np.eye(3)
        a, b = (move + 1) % 3, (move + 2) % 3
        c, s = math.cos(angle), math.sin(angle)
        turn[a, a], turn[a, b], turn[b, a], turn[b, b] = c, -s, s, c
        for r in range(3):
            for k in range(3):
                out[r, k] = (turn[r, 0] * cam_from_obj[0, k] + turn[r, 1] * cam_from_obj[1, k]
                             + turn[r, 2] * cam_from_obj[2, k])
            out[r, 3] = (turn[r, 0] * (cam_from_obj[0, 3] - centre[0])
                         + turn[r, 1] * (cam_from_obj[1, 3] - centre[1])
                         + turn[r, 2] * (cam_from_obj[2, 3] - centre[2]) + centre[r])
    elif move < 5:
        out[move - 3, 3] += shift * centre[2]
    else:
        for r in range(3):
            out[r, 3] *= 1.0 + shift
    return out


@njit(cache=True, nogil=True)
def _search_state(angle: float, shift: float) -> tuple[np.ndarray, np.ndarray]:
    """A pattern search's state before its first move: (state (5,): scores counted (the
    start's 1), the round's next slot, whether the round gained, angle, shift; known
    (12,) bool: the slots whose outcome from the present pose at the present steps is
    known)."""
    return np.array([1.0, 0.0, 0.0, angle, shift]), np.zeros(_SLOTS, np.bool_)


@njit(cache=True, nogil=True)
def _next_slot(state: np.ndarray, known: np.ndarray, evaluations: int,
              min_angle: float) -> int:
    """The slot (move 2 k + sign) that the search scores next, counted in state; -1 once it
    ends (evaluations counted, or the angle below min_angle at a round's start). Known
    slots count without a score; a round without a gain halves the steps."""
    while True:
        if state[1] >= _SLOTS:
            if state[2] == 0.0:
                state[3], state[4] = state[3] / 2, state[4] / 2
                known[:] = False
            state[1], state[2] = 0.0, 0.0
        if (state[0] >= evaluations) | ((state[1] == 0.0) & (state[3] < min_angle)):
            return -1
        slot = int(state[1])
        state[0] += 1.0
        state[1] += 1.0
        if not known[slot]:
            known[slot] = True
            return slot


@njit(cache=True, nogil=True)
def _slot_pose(cam_from_obj: np.ndarray, centre_obj: np.ndarray, slot: int,
              state: np.ndarray) -> np.ndarray:
    """The pose that slot (_next_slot's) moves cam_from_obj (4, 4) to at the state's steps."""
    sign = 1.0 if slot % 2 == 0 else -1.0
    return moved_pose(cam_from_obj, centre_obj, slot // 2, sign * state[3], sign * state[4])


@njit(cache=True, nogil=True)
def _took(state: np.ndarray, known: np.ndarray, slot: int) -> None:
    """Notes in the state that slot's pose raised the score (the search moved there): of the
    new pose's moves, only the move back is known (for a turn or sideways shift, moves 0-4:
    it returns to the pose left, whose score was lower)."""
    state[2] = 1.0
    known[:] = False
    if slot // 2 < 5:
        known[slot ^ 1] = True


# A search under way: its state and known slots (_search_state's), the slot to score next
# (-1: none) and its pose, the best pose so far and its score, and its fixed settings.
Search = namedtuple("Search", "state known slot pose best_pose best centre_obj evaluations "
                              "min_angle")


@njit(cache=True, nogil=True)
def begun(cam_from_obj: np.ndarray, centre_obj: np.ndarray, evaluations: int, angle: float,
          shift: float, min_angle: float, best: float) -> Search:
    """The Search from cam_from_obj (4, 4) of score `best` before its first score (the pose
    to score the start's where it scores none)."""
    state, known = _search_state(angle, shift)
    slot = _next_slot(state, known, evaluations, min_angle)
    pose = _slot_pose(cam_from_obj, centre_obj, slot, state) if slot >= 0 else cam_from_obj
    return Search(state, known, slot, pose, cam_from_obj, best, centre_obj, evaluations,
                  min_angle)


@njit(cache=True, nogil=True)
def stepped(search: Search, value: float) -> Search:
    """The Search after its pose scored value: moved there where that raised the score, and
    at its next slot."""
    best_pose, best = search.best_pose, search.best
    if value > best:
        _took(search.state, search.known, search.slot)
        best_pose, best = search.pose, value
    slot = _next_slot(search.state, search.known, search.evaluations, search.min_angle)
    pose = (_slot_pose(best_pose, search.centre_obj, slot, search.state) if slot >= 0
            else best_pose)
    return Search(search.state, search.known, slot, pose, best_pose, best, search.centre_obj,
                  search.evaluations, search.min_angle)


@njit(cache=True, nogil=True)
def edge_pose_search(cam_from_obj: np.ndarray, centre_obj: np.ndarray, evaluations: int,
                     angle: float, shift: float, min_angle: float, best: float,
                     arguments: tuple) -> tuple[np.ndarray, float, int]:
    """geometry.pose_search.local_search of score_kernels.edge_pose_score(pose, *arguments)
    from cam_from_obj (4, 4) of score `best`: (pose, its score, scores counted)."""
    search = begun(cam_from_obj, centre_obj, evaluations, angle, shift, min_angle, best)
    while search.slot >= 0:
        search = stepped(search, edge_pose_score(search.pose, *arguments))
    return search.best_pose, search.best, int(search.state[0])


@njit(cache=True, nogil=True)
def fit_pose_score(pose: np.ndarray, silhouette: tuple, descriptors: tuple) -> float:
    """pipeline.estimate.scoring.pose_fit of a pose (4, 4): the soft IoU (silhouette_scores'
    arguments after the pose, less `region`) x descriptor_score (its arguments)."""
    return (silhouette_scores(pose, *silhouette, False)[0]
            * descriptor_score(pose, *descriptors))


@njit(cache=True, nogil=True)
def fit_pose_search(cam_from_obj: np.ndarray, centre_obj: np.ndarray, evaluations: int,
                    angle: float, shift: float, min_angle: float, best: float,
                    arguments: tuple) -> tuple[np.ndarray, float, int]:
    """edge_pose_search of fit_pose_score(pose, *arguments): the loop is written for each
    score because numba caches no function that takes another as an argument (compiled
    at each process's start instead, it costs seconds)."""
    search = begun(cam_from_obj, centre_obj, evaluations, angle, shift, min_angle, best)
    while search.slot >= 0:
        search = stepped(search, fit_pose_score(search.pose, *arguments))
    return search.best_pose, search.best, int(search.state[0])


@njit(cache=True, nogil=True)
def placed_poses(rotations: np.ndarray, offsets: np.ndarray, vertices: np.ndarray,
                 faces: np.ndarray, front_sign: int, K_raster: np.ndarray, side: int,
                 cells: int, ray: np.ndarray, mass: float,
                 reference_depth: float) -> tuple[np.ndarray, np.ndarray]:
    """geometry.pose_search.place_views_on_mask's loop: (poses (V, 4, 4), placed (V,) bool)
    of each rotation (V, 3, 3), whose object centre (offsets (V, 3) = rotation @ centre)
    goes on the ray (3,) at the depth where its silhouette's area on the cells x cells grid
    (the mesh (P, 3), (F, 3) drawn at side px through K_raster, front_sign as fill_mesh's)
    matches the mask's mass; not placed where a silhouette is empty."""
    n = rotations.shape[0]
    poses = np.zeros((n, 4, 4))
    placed = np.zeros(n, np.bool_)
    for i in range(n):
        pose = np.eye(4)
        pose[:3, :3] = rotations[i]
        for r in range(3):
            pose[r, 3] = ray[r] * reference_depth - offsets[i, r]
        depth = reference_depth
        ok = True
        for _ in range(2):
            mask, box = silhouette_box_of(pose, vertices, faces, front_sign, K_raster, side)
            # silhouette_cells' coverage summed (each cell a whole count over 8 x 8 samples,
            # so the sum is exact in any order: numpy's, bit for bit).
            area = block_means_in_box(mask, cells, *box).sum()
            if area <= 0:
                ok = False
                break
            depth = depth * math.sqrt(area / mass)
            for r in range(3):
                pose[r, 3] = ray[r] * depth - offsets[i, r]
        poses[i] = pose
        placed[i] = ok
    return poses, placed
