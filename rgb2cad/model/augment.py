"""Image augmentation that keeps intrinsics exact (K is updated, never guessed).

Geometric changes act on aligned colour and depth together; photometric ones on colour only;
sensor noise on depth only (for training with real RGB-D pairs).
"""

from __future__ import annotations

import cv2
import numpy as np

from rgb2cad.geometry.crop import scale_crop_matrix


def random_scale_crop(rng: np.random.Generator, height: int, width: int, out_size: int,
                      zoom: tuple[float, float] = (0.8, 1.25),
                      shift: float = 0.1) -> np.ndarray:
    """A random square crop (zoomed by `zoom`, moved by up to `shift` of its side) of an image,
    as the (3, 3) pixel map onto the out_size output."""
    side = min(height, width) / rng.uniform(*zoom)
    x0 = (width - side) / 2 + rng.uniform(-shift, shift) * side
    y0 = (height - side) / 2 + rng.uniform(-shift, shift) * side
    return scale_crop_matrix(x0, y0, side, out_size)


def inplane_zoom(K: np.ndarray, angle: float, zoom: float):
    """Turn a camera about its optical axis by `angle` and zoom it by `zoom`.

    Returns (new_from_old pixel map (3, 3), new K (3, 3), cam_new_from_cam_old (4, 4)):
    warp the image with the map, use the new K, and left-multiply cam_from_obj by the rotation.
    A rotation about the optical axis maps pixels by K Rz K^-1; zooming keeps the principal
    point and scales the focal length.
    """
    c, s = np.cos(angle), np.sin(angle)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    rotate = K @ rz @ np.linalg.inv(K)
    cx, cy = K[0, 2], K[1, 2]
    scale = np.array([[zoom, 0.0, (1 - zoom) * cx], [0.0, zoom, (1 - zoom) * cy],
                      [0.0, 0.0, 1.0]])
    cam_new_from_old = np.eye(4)
    cam_new_from_old[:3, :3] = rz
    return scale @ rotate, scale @ K, cam_new_from_old


def jitter_colour(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Brightness, contrast, saturation and hue jitter, blur and noise of a uint8 image."""
    img = rgb.astype(np.float32) / 255.0
    img = img * rng.uniform(0.7, 1.3)  # brightness
    mean = img.mean()
    img = (img - mean) * rng.uniform(0.7, 1.3) + mean  # contrast
    grey = img.mean(axis=-1, keepdims=True)
    img = (img - grey) * rng.uniform(0.6, 1.4) + grey  # saturation
    img = np.clip(img, 0.0, 1.0)
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
    hsv[..., 0] = (hsv[..., 0] + rng.uniform(-15, 15)) % 360.0
    img = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    if rng.uniform() < 0.3:
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.3, 1.2))
    img = img + rng.normal(0.0, rng.uniform(0.0, 0.03), img.shape).astype(np.float32)
    return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)


def sensor_noise(depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Make a clean rendered depth map (H, W) look like a depth sensor's: pixels dropped at
    depth edges, holes, depth-dependent Gaussian noise, quantisation."""
    d = depth.astype(np.float32).copy()
    valid = d > 0
    if not valid.any():
        return d
    scale = float(np.median(d[valid]))
    gy, gx = np.gradient(d)
    edges = (np.hypot(gx, gy) > 0.05 * scale) | (cv2.dilate(valid.astype(np.uint8), None) !=
                                                 cv2.erode(valid.astype(np.uint8), None))
    drop = edges & (rng.uniform(size=d.shape) < 0.6)
    for _ in range(rng.integers(0, 4)):  # a few holes
        cy, cx = rng.integers(0, d.shape[0]), rng.integers(0, d.shape[1])
        r = rng.integers(2, max(3, d.shape[0] // 12))
        yy, xx = np.ogrid[: d.shape[0], : d.shape[1]]
        drop |= (yy - cy) ** 2 + (xx - cx) ** 2 < r * r
    noisy = d + rng.normal(0.0, 1.0, d.shape).astype(np.float32) * 0.003 * d * d / scale
    step = 0.002 * scale
    noisy = np.round(noisy / step) * step
    return np.where(valid & ~drop, noisy, 0.0).astype(np.float32)
