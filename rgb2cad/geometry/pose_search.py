"""Local search of a pose that maximises a score (the fit of a model to a photo), and the
placement of a rotation on an object mask: no gradients, so any score will do."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rgb2cad.geometry import search_kernels
from rgb2cad.geometry.crop import scale_crop_matrix
from rgb2cad.geometry.silhouette import CELL_SUPERSAMPLE


def turned_about(cam_from_obj: np.ndarray, centre_obj: np.ndarray,
                 cam_rotation: np.ndarray) -> np.ndarray:
    """cam_from_obj (4, 4) turned by cam_rotation (3, 3, camera frame) about the object point
    centre_obj (3,), which stays where it was in the camera (and so in the image)."""
    centre_cam = cam_from_obj[:3, :3] @ centre_obj + cam_from_obj[:3, 3]
    out = cam_from_obj.copy()
    out[:3, :3] = cam_rotation @ cam_from_obj[:3, :3]
    out[:3, 3] = cam_rotation @ (cam_from_obj[:3, 3] - centre_cam) + centre_cam
    return out


def moved_pose(cam_from_obj: np.ndarray, centre_obj: np.ndarray, move: int, angle: float,
               shift: float) -> np.ndarray:
    """One of the six moves of a pose (move 0..5), signed by the sign of angle and shift:
    turned by angle (radians) about the camera's x, y or z axis through centre_obj (0-2);
    moved by shift x the centre's depth along the camera's x or y (3, 4); or moved by shift
    of its distance along the ray through the object's origin (5). (The compiled
    search_kernels.moved_pose, which the compiled searches move by.)"""
    return search_kernels.moved_pose(np.ascontiguousarray(cam_from_obj, dtype=np.float64),
                                     np.ascontiguousarray(centre_obj, dtype=np.float64),
                                     int(move), float(angle), float(shift))


@dataclass(frozen=True)
class CompiledScore:
    """A score of poses that is one compiled call, kernel(pose, *arguments), whose pattern
    search is one compiled call too: search(start, centre, evaluations, angle, shift,
    min_angle, start's score, arguments) (geometry.search_kernels)."""

    kernel: Callable
    search: Callable
    arguments: tuple

    def __call__(self, cam_from_obj: np.ndarray) -> float:
        return float(self.kernel(np.ascontiguousarray(cam_from_obj, dtype=np.float64),
                                 *self.arguments))


def local_search(score: Callable[[np.ndarray], float], cam_from_obj: np.ndarray,
                 centre_obj: np.ndarray, evaluations: int, angle: float = np.radians(10.0),
                 shift: float = 0.02, min_angle: float = np.radians(1.0),
                 start_score: float | None = None):
    """Pattern search: try each move (moved_pose) both ways and keep every one that raises the
    score; after a round without a gain halve the steps. Stops after `evaluations` scores or
    once the angle falls below min_angle. start_score: the start's score where it is known.
    Moves whose score is known are not scored again, but count all the same, so the search
    ends where scoring them would have: those already tried from the present pose at the
    present steps (the next round repeats the moves after its last gain), and the move back
    of the turn or sideways shift (moves 0-4) that led to the pose, which returns to the
    pose just left, whose score was lower. The rule is search_kernels' (begun, stepped); a
    CompiledScore is searched in one compiled call by it, the same moves and scores.

    Returns (cam_from_obj (4, 4), its score, the number of scores counted)."""
    cam_from_obj = np.ascontiguousarray(cam_from_obj, dtype=np.float64)
    centre_obj = np.ascontiguousarray(centre_obj, dtype=np.float64)
    best = float(score(cam_from_obj) if start_score is None else start_score)
    settings = (int(evaluations), float(angle), float(shift), float(min_angle))
    if isinstance(score, CompiledScore):
        pose, value, used = score.search(cam_from_obj, centre_obj, *settings, best,
                                         score.arguments)
        return pose, float(value), int(used)
    search = search_kernels.begun(cam_from_obj, centre_obj, *settings, best)
    while search.slot >= 0:
        search = search_kernels.stepped(search, float(score(search.pose)))
    return search.best_pose, float(search.best), int(search.state[0])


def moved_along_ray(cam_from_obj: np.ndarray, centre_obj: np.ndarray,
                    factor: float) -> np.ndarray:
    """The pose (4, 4) with the model's point centre_obj (3,) moved along its camera ray to
    `factor` times its depth: the point projects where it did, the model `factor` times
    farther (smaller in the image)."""
    moved = np.array(cam_from_obj, dtype=np.float64)
    centre_cam = moved[:3, :3] @ centre_obj + moved[:3, 3]
    moved[:3, 3] = factor * centre_cam - moved[:3, :3] @ centre_obj
    return moved


def depth_scan(score: Callable[[np.ndarray], float], cam_from_obj: np.ndarray,
               centre_obj: np.ndarray, span: float, steps: int) -> tuple[np.ndarray, float]:
    """The best-scoring of the pose and the poses moved along the centre's ray
    (moved_along_ray) to 1 +- k span / steps times its depth, k = 1..steps: a pattern
    search's depth moves halve from a coarse step and stop at the first local peak, and the
    score along the ray has several. Returns (cam_from_obj (4, 4), its score); the pose
    itself where no other scores higher (ties go to it)."""
    best = np.array(cam_from_obj, dtype=np.float64)
    value = float(score(best))
    for k in range(1, steps + 1):
        for factor in (1 - k * span / steps, 1 + k * span / steps):
            moved = moved_along_ray(cam_from_obj, centre_obj, factor)
            moved_value = float(score(moved))
            if moved_value > value:
                best, value = moved, moved_value
    return best, value


def place_on_mask(vertices: np.ndarray, faces: np.ndarray, rotation: np.ndarray,
                  centre_obj: np.ndarray, K: np.ndarray, image_size: int,
                  mask_cells: np.ndarray, reference_depth: float,
                  winding: int = 0) -> np.ndarray | None:
    """A pose with the given rotation (3, 3) whose silhouette lies on a soft object mask.

    The object's centre goes on the ray through the mask's centroid, at the depth where the
    silhouette's area matches the mask's (the area falls with the square of the depth; two
    estimates, the second measured at the first's depth).

    Args:
        vertices: (P, 3), faces: (F, 3) the mesh; centre_obj: (3,) the point put on the ray;
        K: (3, 3) of the square image of side image_size px; mask_cells: (c, c) in [0, 1] on
        the image's cell grid; reference_depth: a depth at which the whole model is in front
        of the camera (a few times its size); winding: the mesh's
        geometry.silhouette.mesh_winding (its rasters then draw front faces only).
    Returns:
        cam_from_obj (4, 4), or None for an empty mask or an empty silhouette.
    """
    return place_views_on_mask(vertices, faces, rotation[None], centre_obj, K, image_size,
                               mask_cells, reference_depth, winding)[0]


def place_views_on_mask(vertices: np.ndarray, faces: np.ndarray, rotations: np.ndarray,
                        centre_obj: np.ndarray, K: np.ndarray, image_size: int,
                        mask_cells: np.ndarray, reference_depth: float,
                        winding: int = 0) -> list[np.ndarray | None]:
    """place_on_mask of each rotation (V, 3, 3), the mask's ray found once and the
    silhouettes drawn and measured in one compiled call (search_kernels.placed_poses, which
    holds no lock): [cam_from_obj (4, 4) or None] (V,)."""
    cells = mask_cells.shape[0]
    mass = float(mask_cells.sum())
    if mass <= 0 or len(rotations) == 0:
        return [None] * len(rotations)
    stride = image_size / cells
    rows, cols = np.mgrid[:cells, :cells]
    # A cell's centre is at pixel (index + 0.5) * stride - 0.5 (OpenCV pixel centres).
    u = ((cols * mask_cells).sum() / mass + 0.5) * stride - 0.5
    v = ((rows * mask_cells).sum() / mass + 0.5) * stride - 0.5
    ray = np.linalg.solve(K, np.array([u, v, 1.0]))
    ray = ray / ray[2]
    side = cells * CELL_SUPERSAMPLE  # silhouette_cells' rasters
    rotations = np.ascontiguousarray(rotations, dtype=np.float64)
    poses, placed = search_kernels.placed_poses(
        rotations, rotations @ np.asarray(centre_obj, dtype=np.float64),
        np.ascontiguousarray(vertices, dtype=np.float64),
        np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3), -int(winding),
        scale_crop_matrix(0.0, 0.0, image_size, side) @ K, side, cells, ray, mass,
        float(reference_depth))
    return [pose if ok else None for pose, ok in zip(poses, placed, strict=True)]
