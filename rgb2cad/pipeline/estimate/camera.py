"""Intrinsics of a user's photo: given, read from a file, from lens data, or a stated default."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)
DEFAULT_FOV_DEG = 60.0


class CameraError(ValueError):
    """Intrinsics that cannot be used; the message names the option or file and the fix."""


def K_from_values(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def parse_K(text: str) -> np.ndarray:
    """`fx,fy,cx,cy` (pixels, OpenCV convention) to K (3, 3)."""
    try:
        fx, fy, cx, cy = (float(v) for v in text.split(","))
    except ValueError:
        raise CameraError(f"--K {text!r}: expected fx,fy,cx,cy in pixels") from None
    if not np.isfinite([fx, fy, cx, cy]).all():
        raise CameraError(f"--K {text!r}: expected finite numbers")
    if fx <= 0 or fy <= 0:
        raise CameraError(f"--K {text!r}: focal lengths must be positive")
    return K_from_values(fx, fy, cx, cy)


def read_camera_file(path: Path) -> np.ndarray:
    """K from a JSON file with `cam_K` (9 numbers row-major, as BOP's scene_camera.json
    entries) or `K` (3x3)."""
    path = Path(path)
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise CameraError(f"{path}: cannot read camera JSON ({exc})") from None
    K = info.get("cam_K", info.get("K")) if isinstance(info, dict) else None
    if K is None:
        raise CameraError(f'{path}: no intrinsics; write {{"cam_K": [fx, 0, cx, 0, fy, cy, '
                          '0, 0, 1]}')
    try:
        K = np.asarray(K, dtype=np.float64).reshape(3, 3)
    except (TypeError, ValueError):
        raise CameraError(f"{path}: cam_K must be 9 numbers (row-major 3x3) or K a 3x3 "
                          "list of numbers") from None
    if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0):
        raise CameraError(f"{path}: the intrinsics need finite numbers and positive focal "
                          "lengths (K[0][0], K[1][1])")
    return K


def K_from_lens(focal_mm: float, sensor_mm: float, width: int, height: int) -> np.ndarray:
    """Square pixels, principal point at the image centre, f = focal / sensor width x W."""
    f = focal_mm / sensor_mm * width
    return K_from_values(f, f, (width - 1) / 2, (height - 1) / 2)


def default_K(width: int, height: int) -> np.ndarray:
    f = 0.5 * width / np.tan(np.radians(DEFAULT_FOV_DEG) / 2)
    return K_from_values(f, f, (width - 1) / 2, (height - 1) / 2)


def camera_for_image(width: int, height: int, K: str | None = None, camera: Path | None = None,
                     focal_mm: float | None = None, sensor_mm: float | None = None,
                     warn: bool = True) -> np.ndarray:
    """K (3, 3) for one image from the CLI's camera options, in order of precedence."""
    if K is not None:
        return parse_K(K)
    if camera is not None:
        return read_camera_file(camera)
    if focal_mm is not None or sensor_mm is not None:
        if focal_mm is None or sensor_mm is None:
            raise CameraError("--focal-mm and --sensor-mm go together (sensor width in mm)")
        if not (focal_mm > 0 and sensor_mm > 0):
            raise CameraError("--focal-mm and --sensor-mm must be positive")
        return K_from_lens(focal_mm, sensor_mm, width, height)
    if warn:
        log.warning("no intrinsics given (--K, --camera or --focal-mm/--sensor-mm): assuming a "
                    "%.0f-degree horizontal field of view; poses will be off in scale and "
                    "perspective", DEFAULT_FOV_DEG)
    return default_K(width, height)


@dataclass(frozen=True)
class CameraOptions:
    """Where a batch's intrinsics come from, in order of precedence: `K` ("fx,fy,cx,cy"),
    a `camera` JSON file, `focal_mm` with `sensor_mm`, else a stated default."""

    K: str | None = None
    camera: Path | None = None
    focal_mm: float | None = None
    sensor_mm: float | None = None

    def check(self) -> None:
        """CameraError where the options cannot give intrinsics (malformed --K, a camera file
        without them, a focal length without a sensor width), before any photo is read."""
        camera_for_image(64, 64, self.K, self.camera, self.focal_mm, self.sensor_mm, False)

    def for_image(self, width: int, height: int, warn: bool = True) -> np.ndarray:
        """K (3, 3) for one width x height image; CameraError where the options are off."""
        return camera_for_image(width, height, self.K, self.camera, self.focal_mm,
                                self.sensor_mm, warn)
