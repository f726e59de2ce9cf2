"""`track/residuals.png`: per-frame marker and point residuals of each step."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dynahuman_tools.io import atomic_path
from dynahuman_tools.track.io import TrackResult


def plot_residuals(path: Path, result: TrackResult) -> None:
    """Two panels over the frames: marker residual (mm) of steps 1–3 and point residual (mm)
    of steps 2–3; frames with interpolated markers, without a point cloud, or flagged for a
    residual far above the others are shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frames = result.frames
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for ax, kind, steps in ((axes[0], "markers", (1, 2, 3)), (axes[1], "points", (2, 3))):
        for step in steps:
            values = result.residuals.get(f"residual_{kind}_step{step}")
            if values is not None:
                ax.plot(frames, 1000.0 * values, label=f"step {step}", lw=1.2, color=f"C{step - 1}")
        ax.set_ylabel(f"{kind} residual (mm)")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    for name, colour in (("frames_markers_interpolated", "orange"), ("frames_without_points", "grey"),
                         ("frames_flagged", "red")):
        flagged = result.flags.get(name, np.zeros(len(frames), bool))
        for frame in frames[flagged]:
            for ax in axes:
                ax.axvspan(frame - 0.5, frame + 0.5, color=colour, alpha=0.2, lw=0)
    axes[0].set_title("track: orange = markers interpolated, grey = no point cloud, red = flagged", fontsize=9)
    axes[1].set_xlabel("frame")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
