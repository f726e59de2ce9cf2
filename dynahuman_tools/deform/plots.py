"""`deform/surface_error.png`: per frame, how far the point cloud lies from the body."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dynahuman_tools.io import atomic_path


def plot_surface_error(path: Path, frames: np.ndarray, before: np.ndarray, after: np.ndarray,
                       without_points: np.ndarray, borders: np.ndarray | None = None) -> None:
    """Median |point-to-plane| distance (mm) cloud → body per frame, before and after the
    cloth; frames without a cloud marked on the axis, chunk overlaps shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.2), dpi=110)
    ax.plot(frames, before * 1000, "-o", ms=2.5, label="body without cloth")
    ax.plot(frames, after * 1000, "-o", ms=2.5, label="deformed body")
    if without_points.any():
        ax.plot(frames[without_points], np.zeros(int(without_points.sum())), "rx",
                label="no point cloud (interpolated)")
    for row in [] if borders is None else borders:
        ax.axvspan(frames[row] - 0.5, frames[row] + 0.5, color="0.9", lw=0, zorder=0)
    ax.set_xlabel("frame")
    ax.set_ylabel("median cloud → body distance (mm)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
