"""The loss curves of a training run (RUN/losses.png)."""

from __future__ import annotations

import json
from pathlib import Path


def plot_losses(log_path: Path, png_path: Path) -> None:
    """Loss curves of log.jsonl (smoothed) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    records = [json.loads(line) for line in Path(log_path).read_text().splitlines() if line]
    names = sorted({k for r in records for k in r if k.endswith("_loss")})
    fig, axes = plt.subplots(len(names), 1, figsize=(7, 1.8 * len(names)), sharex=True,
                             squeeze=False)
    steps = np.array([r["step"] for r in records])
    for ax, name in zip(axes[:, 0], names, strict=True):
        # NaN where a loss is not trained (e.g. triplet in alternate's step 2): a gap, no line.
        values = np.array([r.get(name, np.nan) for r in records], dtype=float)
        ax.plot(steps, values, lw=0.5, alpha=0.4)
        w = max(1, int(np.isfinite(values).sum()) // 20)
        if np.isfinite(values).sum() >= 10:
            smooth = np.convolve(np.nan_to_num(values), np.ones(w) / w, mode="same")
            counts = np.convolve(np.isfinite(values).astype(float), np.ones(w) / w, mode="same")
            ax.plot(steps, np.where(np.isfinite(values), smooth / np.maximum(counts, 1e-9),
                                    np.nan), lw=1.5)
        ax.set_ylabel(name.removesuffix("_loss"), fontsize=8)
    axes[-1, 0].set_xlabel("step")
    fig.tight_layout()
    fig.savefig(png_path, dpi=100)
    plt.close(fig)
