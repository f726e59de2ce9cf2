"""Step 3 must keep step 2's fit: the residual guard, and what happens to frames that break it.

Smoothing trades residual for steadiness; on fast motion or at a low frame rate it can trade
far too much. The guard lets each frame leave step 3 with a marker and a point residual of
at most `max(guard_ratio × r₂, r₂ + guard_margin)`, r₂ its step-2 value. Frames above that
are re-solved in a window around them: their temporal weights and their neighbours' ×
`guard_relax` (again on each retry, up to `guard_retries` times), restarted from step 2's
pose, with `HOLD` frames on each side of the window kept as they are so the window joins
the rest smoothly. Frames still above the limit take step 2's pose, blended into step 3's
over `FALLBACK_RAMP` frames on each side so the motion does not jump.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import binary_dilation, distance_transform_edt, label

from dynahuman_tools.track.config import TrackConfig
from dynahuman_tools.track.fit import Motion, blend_motions

WINDOW_PAD = 3  # frames beyond the relaxed ones that may move in a re-solve (fully smoothed)
HOLD = 2  # frames on each side of a re-solve window that stay put
FALLBACK_RAMP = 2

# solve(rows, start, relax, hold): step 3 of the consecutive `rows` [W] from `start` (W frames)
# with the temporal weights × relax [W] and the `hold` [W] bool frames kept;
# evaluate(motion, rows): the residuals of `motion` (all frames) at `rows`.
Solve = Callable[[np.ndarray, Motion, np.ndarray, np.ndarray], Motion]


@dataclass
class Residuals:
    """Per-frame marker and point residuals, [F] each (m; NaN where a frame has none)."""

    markers: np.ndarray
    points: np.ndarray

    @classmethod
    def of(cls, markers: np.ndarray, points: np.ndarray | None) -> Residuals:
        """From `evaluate.residuals`' pair (points None without any scan)."""
        return cls(np.asarray(markers, np.float64),
                   np.full(len(markers), np.nan) if points is None else np.asarray(points, np.float64))

    def take(self, rows: np.ndarray) -> Residuals:
        return Residuals(self.markers[rows], self.points[rows])

    def put(self, rows: np.ndarray, other: Residuals) -> Residuals:
        """A copy with `rows` replaced by `other`'s values."""
        markers, points = self.markers.copy(), self.points.copy()
        markers[rows], points[rows] = other.markers, other.points
        return Residuals(markers, points)


Evaluate = Callable[[Motion, np.ndarray], Residuals]


@dataclass
class GuardedMotion:
    """Step 3's motion of F frames once the guard holds, with its residuals.

    retries [F] int: how many times each frame was re-solved with less smoothing;
    fallback [F] bool: frames that took step 2's pose (their neighbours are blended).
    """

    motion: Motion
    residuals: Residuals
    retries: np.ndarray
    fallback: np.ndarray


def breaches(residuals: Residuals, reference: Residuals, config: TrackConfig) -> np.ndarray:
    """[F] bool: frames whose marker or point residual exceeds the guard's limit from its
    `reference` (step 2) value; a term without a value (NaN) never does."""
    def above(value: np.ndarray, ref: np.ndarray) -> np.ndarray:
        limit = np.maximum(config.guard_ratio * ref, ref + config.guard_margin)
        return np.nan_to_num(value, nan=-np.inf) > np.nan_to_num(limit, nan=np.inf)

    return above(residuals.markers, reference.markers) | above(residuals.points, reference.points)


def keep_step2_fit(step2: Motion, step3: Motion, reference: Residuals, solve: Solve,
                   evaluate: Evaluate, config: TrackConfig) -> GuardedMotion:
    """Hold `step3` (F frames) to `step2`'s fit, whose residuals are `reference`."""
    frames = len(step3.transl)
    motion = step3
    residuals = evaluate(motion, np.arange(frames))
    relax = np.ones(frames)
    retries = np.zeros(frames, np.int64)
    for _ in range(config.guard_retries):
        bad = breaches(residuals, reference, config)
        if not bad.any():
            break
        retries[bad] += 1
        # An acceleration sample spans three frames: relax one more on each side, so the
        # bad frame's neighbours may bend towards it too.
        relaxed = binary_dilation(bad, iterations=1)
        relax[relaxed] *= config.guard_relax
        start = blend_motions(motion, step2, relaxed.astype(np.float64))
        motion, rows = resolve_windows(start, relaxed, relax, solve)
        residuals = residuals.put(rows, evaluate(motion, rows))
    motion, residuals, fallback = fall_back(motion, residuals, step2, reference, evaluate, config)
    return GuardedMotion(motion, residuals, retries, fallback)


def resolve_windows(motion: Motion, relaxed: np.ndarray, relax: np.ndarray,
                    solve: Solve) -> tuple[Motion, np.ndarray]:
    """(`motion` re-solved in a window around each run of `relaxed` [F] bool frames, the
    rows that moved). Windows reach `WINDOW_PAD` frames beyond the run, plus `HOLD` held
    frames on each side (fewer at the sequence's ends)."""
    frames = len(relaxed)
    runs, count = label(binary_dilation(relaxed, iterations=WINDOW_PAD))
    moved = []
    for run in range(1, count + 1):
        inside = np.flatnonzero(runs == run)
        rows = np.arange(max(inside[0] - HOLD, 0), min(inside[-1] + 1 + HOLD, frames))
        hold = (rows < inside[0]) | (rows > inside[-1])
        motion = motion.put(rows, solve(rows, motion.take(rows), relax[rows], hold))
        moved.append(inside)
    return motion, np.concatenate(moved)


def fall_back(motion: Motion, residuals: Residuals, step2: Motion, reference: Residuals,
              evaluate: Evaluate, config: TrackConfig) -> tuple[Motion, Residuals, np.ndarray]:
    """(motion, its residuals, [F] bool frames pinned to step 2) with every frame within the
    guard: breaching frames take `step2`'s pose, their neighbours a ramp between the two.

    A ramp can push a neighbour over its limit; it is then pinned too, so this ends after
    at most F rounds (a pinned frame has step 2's residual)."""
    pinned = np.zeros(len(motion.transl), bool)
    bad = breaches(residuals, reference, config)
    blended = motion
    while bad.any():
        pinned |= bad
        weight = fallback_weights(pinned)
        blended = blend_motions(motion, step2, weight)
        rows = np.flatnonzero(weight > 0)
        residuals = residuals.put(rows, evaluate(blended, rows))
        bad = breaches(residuals, reference, config) & ~pinned
    return blended, residuals, pinned


def fallback_weights(pinned: np.ndarray, ramp: int = FALLBACK_RAMP) -> np.ndarray:
    """[F] weight of step 2's pose: 1 at `pinned` frames [F] bool, falling linearly to 0 over
    `ramp` frames on each side."""
    if not pinned.any():
        return np.zeros(len(pinned))
    distance = distance_transform_edt(~pinned)
    return np.clip(1.0 - distance / (ramp + 1), 0.0, 1.0)
