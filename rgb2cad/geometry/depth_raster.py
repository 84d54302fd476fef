"""Z-depth of a mesh at a pose, rasterised by a compiled loop (geometry.raster_kernels): what
the depth branch would see of the model there, without Blender (estimation renders its pose
candidates with it)."""

from __future__ import annotations

import numpy as np

from rgb2cad.geometry.raster_kernels import depth_of


def depth_map(vertices: np.ndarray, faces: np.ndarray, K: np.ndarray, cam_from_obj: np.ndarray,
              height: int, width: int, winding: int = 0) -> np.ndarray:
    """Z-depth (H, W) of a mesh (V, 3), (F, 3) at a pose, 0 where it is not seen.

    A pixel (u, v) is sampled at its centre, the integer coordinates (OpenCV's convention);
    it is covered where its centre lies inside a triangle (edges included), and takes the
    nearest triangle's depth there, interpolated as 1 / z is (linear in the image for a plane).
    Triangles with a vertex behind the camera are dropped. Units are those of the vertices
    and the translation. winding (geometry.silhouette.mesh_winding) 1 or -1 skips the back
    faces of a closed mesh, which lie behind its front faces.
    """
    return depth_of(np.ascontiguousarray(cam_from_obj, dtype=np.float64),
                    np.ascontiguousarray(vertices, dtype=np.float64),
                    np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3), -int(winding),
                    np.ascontiguousarray(K, dtype=np.float64), height, width)
