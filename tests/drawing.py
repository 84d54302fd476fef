"""Pictures of meshes for tests: drawn with OpenCV, no Blender needed."""

import cv2
import numpy as np


def flat_shaded(vertices: np.ndarray, faces: np.ndarray, pose: np.ndarray, K: np.ndarray,
                size: int = 128) -> np.ndarray:
    """A flat-shaded picture (size, size, 3) uint8 of a mesh at a pose (cam_from_obj 4x4):
    each face a grey by its normal, drawn far to near on a dark background."""
    image = np.full((size, size, 3), 20, np.uint8)
    points = vertices @ pose[:3, :3].T + pose[:3, 3]
    uv = points @ K.T
    uv = uv[:, :2] / uv[:, 2:]
    normals = np.cross(points[faces[:, 1]] - points[faces[:, 0]],
                       points[faces[:, 2]] - points[faces[:, 0]])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    for i in np.argsort(-points[faces].mean(axis=1)[:, 2]):
        if normals[i] @ points[faces[i]].mean(axis=0) >= 0:
            continue
        grey = int(60 + 190 * abs(normals[i] @ np.array([0.3, -0.5, -0.8]) / 1.0))
        cv2.fillConvexPoly(image, np.round(uv[faces[i]] * 16).astype(np.int32),
                           (grey, grey, grey), shift=4)
    return image
