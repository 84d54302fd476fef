"""Reading Blender's multilayer EXR output."""

from __future__ import annotations

from pathlib import Path

import numpy as np

DEPTH_CHANNEL_SUFFIX = "Depth.Z"
# Blender writes about 1e10 where a ray hits nothing; anything this far is background.
BACKGROUND_DEPTH = 1e9


def read_exr_depth(path: Path) -> np.ndarray:
    """z-depth (H, W) float32 from a Blender multilayer EXR, 0 where no surface was hit."""
    import OpenEXR

    try:
        exr = OpenEXR.File(str(path), separate_channels=True)
    except Exception as exc:
        raise OSError(f"{path}: cannot read EXR ({exc}); delete it and render again") from None
    for part in exr.parts:
        for name, channel in part.channels.items():
            if name.endswith(DEPTH_CHANNEL_SUFFIX):
                depth = np.asarray(channel.pixels, dtype=np.float32)
                depth = np.where(np.isfinite(depth) & (depth < BACKGROUND_DEPTH), depth, 0.0)
                return depth.astype(np.float32)
    raise OSError(f"{path}: no '{DEPTH_CHANNEL_SUFFIX}' channel; render with the Z pass enabled")
