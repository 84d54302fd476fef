"""Pinhole cameras in the OpenCV convention (x right, y down, z forward).

Pixel centres lie at integer coordinates: pixel (row i, column j) is centred on (u, v) = (j, i).
"""

from __future__ import annotations

import numpy as np

# Blender (OpenGL) cameras look down -z with +y up; OpenCV looks down +z with +y down.
# The two camera frames differ by a rotation of pi about the camera's x axis.
_CV_FROM_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def opencv_from_blender_camera(world_from_cam_blender: np.ndarray) -> np.ndarray:
    """Convert a Blender camera pose to the OpenCV camera frame.

    Args:
        world_from_cam_blender: (..., 4, 4) Blender camera `matrix_world` (OpenGL camera frame).
    Returns:
        (..., 4, 4) world_from_cam with the OpenCV camera frame.

    This is the one place where Blender's camera frame is converted. The flip is its own
    inverse, so `opencv_from_blender_camera(world_from_cam_cv)` gives the Blender pose that
    renders from an OpenCV pose.
    """
    return np.asarray(world_from_cam_blender, dtype=np.float64) @ _CV_FROM_GL


def intrinsics_from_fov(size: int, fov_deg: float) -> np.ndarray:
    """K (3, 3) of a square `size` x `size` image with horizontal field of view `fov_deg`.

    The principal point is the image centre in OpenCV pixel coordinates, ((W-1)/2, (H-1)/2).
    """
    if not 0.0 < fov_deg < 180.0:
        raise ValueError(f"field of view must lie in (0, 180) degrees, got {fov_deg}")
    f = 0.5 * size / np.tan(np.radians(fov_deg) / 2.0)
    c = (size - 1) / 2.0
    return np.array([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]])


def invert_pose(b_from_a: np.ndarray) -> np.ndarray:
    """Inverse (..., 4, 4) of rigid transforms (..., 4, 4)."""
    b_from_a = np.asarray(b_from_a, dtype=np.float64)
    rot = b_from_a[..., :3, :3]
    t = b_from_a[..., :3, 3]
    out = np.zeros_like(b_from_a)
    rot_t = np.swapaxes(rot, -1, -2)
    out[..., :3, :3] = rot_t
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rot_t, t)
    out[..., 3, 3] = 1.0
    return out


def transform_points(b_from_a: np.ndarray, points_a: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to points (N, 3); returns (N, 3)."""
    return points_a @ b_from_a[:3, :3].T + b_from_a[:3, 3]


def project(K: np.ndarray, cam_from_obj: np.ndarray, points_obj: np.ndarray) -> np.ndarray:
    """Project object points (N, 3) to pixels (N, 2) as (u, v).

    Points behind the camera give meaningless pixels; callers check z > 0 themselves.
    """
    p_cam = transform_points(cam_from_obj, points_obj)
    uvw = p_cam @ K.T
    return uvw[:, :2] / uvw[:, 2:3]


def pixel_rays(K: np.ndarray, height: int, width: int) -> np.ndarray:
    """Camera-frame ray directions (H, W, 3) with z = 1, through every pixel centre."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    uv1 = np.stack([u, v, np.ones_like(u)], axis=-1)
    return uv1 @ np.linalg.inv(K).T


def backproject_pixels(
    rows: np.ndarray, cols: np.ndarray, z: np.ndarray, K: np.ndarray, cam_from_obj: np.ndarray
) -> np.ndarray:
    """Object-frame points (M, 3) of pixels (rows, cols: (M,) integers) with z-depths (M,)."""
    uv1 = np.stack([cols, rows, np.ones_like(rows)], axis=-1).astype(np.float64)
    p_cam = (uv1 @ np.linalg.inv(K).T) * np.asarray(z, dtype=np.float64)[:, None]
    return transform_points(invert_pose(cam_from_obj), p_cam)


def backproject_depth(
    depth: np.ndarray, K: np.ndarray, cam_from_obj: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Lift a z-depth map (H, W) to object-frame points.

    Returns:
        points_obj: (M, 3) for the M pixels with depth > 0, in row-major pixel order.
        pixels: (M, 2) integer (row, column) of those pixels.
    """
    rows, cols = np.nonzero(depth > 0)
    points = backproject_pixels(rows, cols, depth[rows, cols], K, cam_from_obj)
    return points, np.stack([rows, cols], axis=-1)
