"""Step 3: temporal smoothing against markers and point clouds, in overlapping chunks.

The sequence is cut into chunks of `chunk_frames` frames overlapping by at least
`chunk_overlap` (evenly spread; one chunk if the sequence is shorter). Each chunk is
fitted on its own (a stage unit), then the chunks are blended with linear ramps across
each overlap, so the result has no jump where one chunk hands over to the next.
Each chunk is held to step 2's fit per frame by `guard.keep_step2_fit`.
"""

from __future__ import annotations

import math

import numpy as np
from torch import Tensor

from dynahuman_tools.track import evaluate
from dynahuman_tools.track.config import TrackConfig
from dynahuman_tools.track.fit import Motion, Smoothing, nearest_rotation
from dynahuman_tools.track.guard import GuardedMotion, Residuals, keep_step2_fit
from dynahuman_tools.track.io import MarkerTrack, Scan
from dynahuman_tools.track.kinematics import FitBody
from dynahuman_tools.track.step2 import refine


def chunk_ranges(num_frames: int, chunk: int, overlap: int) -> list[tuple[int, int]]:
    """[(start, stop)] row ranges of full-length chunks covering `num_frames` rows, spread
    evenly so that neighbours overlap by at least `overlap` rows."""
    if num_frames <= chunk:
        return [(0, num_frames)]
    count = math.ceil((num_frames - overlap) / (chunk - overlap))
    starts = np.round(np.linspace(0, num_frames - chunk, count)).astype(int)
    return [(int(s), int(s) + chunk) for s in starts]


def blend_weights(ranges: list[tuple[int, int]], num_frames: int) -> np.ndarray:
    """[C, F] weights of each chunk per row: 1 inside, linear ramps across each overlap
    (0 → 1 over the rows shared with the previous chunk, 1 → 0 over those shared with
    the next), normalised to sum to 1 per row."""
    weights = np.zeros((len(ranges), num_frames))
    rows = np.arange(num_frames)
    for c, (start, stop) in enumerate(ranges):
        left = ranges[c - 1][1] - start if c > 0 else 0
        right = stop - ranges[c + 1][0] if c + 1 < len(ranges) else 0
        rise = (rows - start + 1) / (left + 1)
        fall = (stop - rows) / (right + 1)
        inside = (rows >= start) & (rows < stop)
        weights[c] = np.where(inside, np.clip(np.minimum(rise, fall), 0.0, 1.0), 0.0)
    return weights / weights.sum(0, keepdims=True)


def blend_chunks(chunks: list[Motion], ranges: list[tuple[int, int]], num_frames: int) -> Motion:
    """One motion of `num_frames` rows from overlapping chunk motions: weighted means of the
    local axis-angles and translations, and of the root rotations projected back onto SO(3)."""
    weights = blend_weights(ranges, num_frames)
    num_joints = chunks[0].local.shape[1]
    root = np.zeros((num_frames, 3, 3))
    local = np.zeros((num_frames, num_joints, 3))
    transl = np.zeros((num_frames, 3))
    for w, motion, (start, stop) in zip(weights, chunks, ranges):
        w = w[start:stop]
        root[start:stop] += w[:, None, None] * motion.root
        local[start:stop] += w[:, None, None] * motion.local
        transl[start:stop] += w[:, None] * motion.transl
    return Motion(nearest_rotation(root), local, transl)


def fit_step3(fit_body: FitBody, free: Tensor, config: TrackConfig, motion: Motion, shape: Tensor,
              track: MarkerTrack, scans: list[Scan | None], fps: float,
              reference: Residuals | None = None) -> GuardedMotion:
    """Smooth one chunk (rows of the step-2 `motion`, `track`, `scans`, captured at `fps` Hz)
    with the temporal terms on, then hold every frame to its step-2 residuals `reference`
    (computed from `motion` when not given)."""
    shape_np = shape.detach().numpy()

    def solve(rows: np.ndarray, start: Motion, relax: np.ndarray | None, hold: np.ndarray | None) -> Motion:
        return refine(fit_body, free, config, start, shape, track.take(rows), [scans[r] for r in rows],
                      smoothing=Smoothing(fps, relax), rounds=config.step3_rounds,
                      iterations=config.step3_iterations, hold=hold)

    def residuals(fitted: Motion, rows: np.ndarray) -> Residuals:
        part = fitted.take(rows)
        return Residuals.of(*evaluate.residuals(fit_body.body, config.layout, shape_np, part.pose(), part.transl,
                                                track.take(rows), [scans[r] for r in rows]))

    everything = np.arange(len(motion.transl))
    reference = residuals(motion, everything) if reference is None else reference
    smoothed = solve(everything, motion, None, None)
    return keep_step2_fit(motion, smoothed, reference, solve, residuals, config)
