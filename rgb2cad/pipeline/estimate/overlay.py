"""Pictures of estimates: the model's projected outline at a pose, and matched keypoints."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from rgb2cad.geometry.silhouette import silhouette_mask


def draw_estimate(rgb: np.ndarray, vertices: np.ndarray, faces: np.ndarray, K: np.ndarray,
                  cam_from_obj: np.ndarray, keypoints: np.ndarray, colour=(0, 255, 0),
                  reference: np.ndarray | None = None) -> np.ndarray:
    """RGB copy with the outline at `cam_from_obj` (green), the outline at `reference`
    (e.g. the ground truth, blue) and keypoints (N, 2) (yellow dots)."""
    out = rgb.copy()
    h, w = rgb.shape[:2]
    for pose, col in ((reference, (60, 120, 255)), (cam_from_obj, colour)):
        if pose is None:
            continue
        mask = silhouette_mask(vertices, faces, K, pose, h, w).astype(np.uint8)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, col, max(1, round(min(h, w) / 240)))
    for u, v in np.round(keypoints).astype(int):
        cv2.circle(out, (int(u), int(v)), max(2, round(min(h, w) / 160)), (255, 220, 0), -1)
    return out


def write_png(path: Path, rgb: np.ndarray) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1]))
