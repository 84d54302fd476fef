"""Reading Blender's multilayer EXR output."""

from __future__ import annotations

from pathlib import Path

import numpy as np

DEPTH_CHANNEL_SUFFIX = "Depth.Z"
# Blender writes about 1e10 where a ray hits nothing; anything this far is background.
BACKGROUND_DEPTH = 1e9


def read_exr_depth(path: Path) -> np.ndarray:
    """z-depth (H, W) float32 from a Blender multilayer EXR, 0 where no surface was hit."""
    depth = _find(_channels(path), path, DEPTH_CHANNEL_SUFFIX)
    return np.where(np.isfinite(depth) & (depth < BACKGROUND_DEPTH), depth, 0.0).astype(np.float32)


def _channels(path: Path) -> dict:
    import OpenEXR

    try:
        exr = OpenEXR.File(str(path), separate_channels=True)
    except Exception as exc:
        raise OSError(f"{path}: cannot read EXR ({exc}); delete it and render again") from None
    return {name: channel.pixels for part in exr.parts for name, channel in part.channels.items()}


def _find(channels: dict, path: Path, suffix: str) -> np.ndarray:
    for name, pixels in channels.items():
        if name.endswith(suffix):
            return np.asarray(pixels, dtype=np.float32)
    raise OSError(f"{path}: no '{suffix}' channel; render with that pass enabled")


def linear_to_srgb_uint8(linear: np.ndarray) -> np.ndarray:
    """sRGB-encoded uint8 of linear colour in [0, 1] (values outside are clipped)."""
    c = np.clip(linear, 0.0, 1.0)
    srgb = np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1 / 2.4) - 0.055)
    return np.round(srgb * 255.0).astype(np.uint8)


def read_exr_rgbd(path: Path, object_index: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Colour (H, W, 3) uint8 sRGB and the object's z-depth (H, W) float32 from a multilayer
    EXR with Combined, Depth and Object Index passes; depth is 0 off the object (background
    and clutter)."""
    channels = _channels(path)
    rgb = np.stack([_find(channels, path, f"Combined.{c}") for c in "RGB"], axis=-1)
    depth = _find(channels, path, DEPTH_CHANNEL_SUFFIX)
    index = _find(channels, path, "IndexOB.X") if any(
        n.endswith("IndexOB.X") for n in channels) else _find(channels, path, "Object Index.X")
    on_object = (np.abs(index - object_index) < 0.5) & np.isfinite(depth)
    on_object &= depth < BACKGROUND_DEPTH
    return linear_to_srgb_uint8(rgb), np.where(on_object, depth, 0.0).astype(np.float32)
