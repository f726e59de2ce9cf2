"""Step 2: every frame on its own against its markers and point cloud, from step 1.

Frames are independent, so a unit solves a batch of them as one L-BFGS problem (the
objective is a sum of per-frame terms). Correspondences between the body samples and
the scan are re-paired `step2_rounds` times (ICP-style).

On fast motion step 1's smooth fit can put a limb in a local minimum (an arm flipped or
twisted at a swing's extreme) that a per-frame fit at the final robust scale cannot leave:
a marker 20 cm off barely pulls. Those frames (a marker far off, or a marker residual far
above their neighbours') are re-solved from other starts (`restart_stuck_frames`): with
step 1's wide scales, and from their neighbours' poses, sweeping both ways so a good pose
walks into a run of bad frames; each frame keeps the start with the lowest objective.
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


def solve(fit_body: FitBody, free: Tensor, config: TrackConfig, motion: Motion, shape: Tensor,
          track: MarkerTrack, scans: list[Scan | None], *, smoothing: Smoothing | None, rounds: int,
          iterations: int, hold: np.ndarray | None = None, wide_scales: tuple[float, ...] = (),
          wide_iterations: int = 0) -> BodyFit:
    """The fit of `motion` (rows = `track` rows = `scans`) to markers and scans with a fixed
    shape: `wide_iterations` against the markers alone at each of the `wide_scales` (m),
    then `rounds` × (re-pairing, `iterations` of L-BFGS); see `refine`."""
    has_points = any(s is not None for s in scans)
    correspondences = ScanCorrespondences(scans, config.max_point_distance) if has_points else None
    obs = Observations(torch.from_numpy(track.positions), torch.from_numpy(track.confidence), correspondences)
    fit = BodyFit(fit_body, free, config, motion, shape, obs, smoothing=smoothing, hold=hold)
    for scale in wide_scales:
        fit.solve(wide_iterations, marker_scale=scale)
    for _ in range(max(rounds, 1)):
        fit.update_correspondences()
        fit.solve(iterations, use_points=has_points)
    fit.update_correspondences()
    return fit


def refine(fit_body: FitBody, free: Tensor, config: TrackConfig, motion: Motion, shape: Tensor,
           track: MarkerTrack, scans: list[Scan | None], *, smoothing: Smoothing | None, rounds: int,
           iterations: int, hold: np.ndarray | None = None) -> Motion:
    """Fit `motion` (rows = `track` rows = `scans`) to markers and scans with a fixed shape,
    with `smoothing`'s temporal terms (None: frames independent), keeping the `hold` [F] bool
    rows as they are. Frames without a scan are fitted to their markers only."""
    return solve(fit_body, free, config, motion, shape, track, scans, smoothing=smoothing, rounds=rounds,
                 iterations=iterations, hold=hold).motion()


def fit_step2(fit_body: FitBody, free: Tensor, config: TrackConfig, motion: Motion, shape: Tensor,
              track: MarkerTrack, scans: list[Scan | None]) -> Motion:
    """Per-frame refinement of a batch of consecutive frames (no temporal terms), with the
    frames stuck in a local minimum re-started (`restart_stuck_frames`)."""
    fit = solve(fit_body, free, config, motion, shape, track, scans, smoothing=None,
                rounds=config.step2_rounds, iterations=config.step2_iterations)
    return restart_stuck_frames(fit_body, free, config, fit, shape, track, scans)


class BestFits:
    """The best fit found so far of each of F frames: motion, objective [F] and marker
    distances [F, K] (m), with the observed markers' confidence [F, K]."""

    def __init__(self, fit: BodyFit, use_points: bool):
        self.use_points = use_points
        self.motion = fit.motion()
        self.cost = fit.frame_objective(use_points=use_points)
        self.distances = fit.marker_distances()
        self.confidence = fit.obs.confidence.double().numpy()

    def offer(self, rows: np.ndarray, fit: BodyFit) -> np.ndarray:
        """Keep `fit`'s frames (one per row of `rows`) whose objective is lower; → [len(rows)] kept."""
        cost = fit.frame_objective(use_points=self.use_points)
        better = cost < self.cost[rows]
        kept = rows[better]
        self.motion = self.motion.put(kept, fit.motion().take(np.flatnonzero(better)))
        self.cost[kept], self.distances[kept] = cost[better], fit.marker_distances()[better]
        return better

    def mean_distance(self) -> np.ndarray:
        """[F] confidence-weighted mean marker distance (m)."""
        return (self.confidence * self.distances).sum(1) / np.maximum(self.confidence.sum(1), 1e-6)

    def far_frames(self, far: float) -> np.ndarray:
        """[F] bool: frames with an observed marker more than `far` (m) from the body."""
        return ((self.distances > far) & (self.confidence > 0)).any(1)


def outlier_frames(distance: np.ndarray, config: TrackConfig) -> np.ndarray:
    """[F] bool: frames whose marker distance [F] (m) exceeds both `restart_ratio` × and
    `restart_margin` (m) + the smaller of its neighbours' (consecutive frames)."""
    padded = np.concatenate([[np.inf], distance, [np.inf]])
    neighbours = np.minimum(padded[:-2], padded[2:])
    return distance > np.maximum(config.restart_ratio * neighbours, neighbours + config.restart_margin)


def neighbour_start(motion: Motion, rows: np.ndarray, step: int) -> Motion:
    """The frames `rows` with the local joint angles of frame row + `step` (their own root
    rotation and translation, which the torso markers fix well even where a limb is lost)."""
    return Motion(motion.root[rows], motion.local[rows + step], motion.transl[rows])


def restart_stuck_frames(fit_body: FitBody, free: Tensor, config: TrackConfig, fit: BodyFit, shape: Tensor,
                         track: MarkerTrack, scans: list[Scan | None]) -> Motion:
    """`fit`'s motion with the frames that look stuck re-solved from other starts, each frame
    keeping the fit with the lowest objective (`BodyFit.frame_objective`):

    - frames with a marker beyond `restart_far` (m), where the robust marker term has all but
      given up on it, and outlier frames (`outlier_frames`) are re-solved from where they are,
      first against the markers alone at step 1's wide robust scales (1 m, then
      `marker_scale_step1`, `restart_wide_iterations` each: a limb 20 cm off needs them);
    - those frames, then the outlier frames are re-solved from the previous frame's, then
      the next frame's pose; up to `restart_passes` rounds while some frame improves, so a
      good pose walks one frame further into a run of bad ones each round.
    """
    best = BestFits(fit, use_points=any(s is not None for s in scans))

    def retry(rows: np.ndarray, start: Motion, wide_scales: tuple[float, ...] = ()) -> np.ndarray:
        trial = solve(fit_body, free, config, start, shape, track.take(rows), [scans[r] for r in rows],
                      smoothing=None, rounds=config.step2_rounds, iterations=config.step2_iterations,
                      wide_scales=wide_scales, wide_iterations=config.restart_wide_iterations)
        return best.offer(rows, trial)

    stuck = best.far_frames(config.restart_far) | outlier_frames(best.mean_distance(), config)
    if config.restart_passes > 0 and stuck.any():
        retry(np.flatnonzero(stuck), best.motion.take(np.flatnonzero(stuck)), (1.0, config.marker_scale_step1))
    frames = np.arange(len(best.cost))
    for _ in range(config.restart_passes):
        improved = False
        for step in (-1, 1):
            # The first pass also tries the frames that were stuck, even where the wide re-solve
            # fitted the markers: it may have landed in another minimum (a twisted arm).
            bad = outlier_frames(best.mean_distance(), config) | stuck
            rows = frames[bad & (frames + step >= 0) & (frames + step < len(frames))]
            if len(rows):
                improved |= bool(retry(rows, neighbour_start(best.motion, rows, step)).any())
        stuck[:] = False
        if not improved:
            break
    return best.motion
