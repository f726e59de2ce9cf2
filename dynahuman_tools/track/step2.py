"""Step 2: every frame on its own against its markers and point cloud, from step 1.

Frames are independent, so a unit solves a batch of them as one L-BFGS problem (the
objective is a sum of per-frame terms). Correspondences between the body samples and
the scan are re-paired `step2_rounds` times (ICP-style).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from dynahuman_tools.track.config import TrackConfig
from dynahuman_tools.track.fit import BodyFit, Motion, Observations, Smoothing
from dynahuman_tools.track.io import MarkerTrack, Scan
from dynahuman_tools.track.kinematics import FitBody
from dynahuman_tools.track.losses import ScanCorrespondences


def refine(fit_body: FitBody, free: Tensor, config: TrackConfig, motion: Motion, shape: Tensor,
           track: MarkerTrack, scans: list[Scan | None], *, smoothing: Smoothing | None, rounds: int,
           iterations: int, hold: np.ndarray | None = None) -> Motion:
    """Fit `motion` (rows = `track` rows = `scans`) to markers and scans with a fixed shape,
    with `smoothing`'s temporal terms (None: frames independent), keeping the `hold` [F] bool
    rows as they are. Frames without a scan are fitted to their markers only."""
    has_points = any(s is not None for s in scans)
    correspondences = ScanCorrespondences(scans, config.max_point_distance) if has_points else None
    obs = Observations(torch.from_numpy(track.positions), torch.from_numpy(track.confidence), correspondences)
    fit = BodyFit(fit_body, free, config, motion, shape, obs, smoothing=smoothing, hold=hold)
    for _ in range(max(rounds, 1)):
        fit.update_correspondences()
        fit.solve(iterations, use_points=has_points)
    return fit.motion()


def fit_step2(fit_body: FitBody, free: Tensor, config: TrackConfig, motion: Motion, shape: Tensor,
              track: MarkerTrack, scans: list[Scan | None]) -> Motion:
    """Per-frame refinement of a batch of frames (no temporal terms)."""
    return refine(fit_body, free, config, motion, shape, track, scans, smoothing=None,
                  rounds=config.step2_rounds, iterations=config.step2_iterations)
