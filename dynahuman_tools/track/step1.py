"""Step 1: the whole sequence against the markers, with temporal smoothness and a shape prior.

1. global rotation + translation per frame from the torso markers (Kabsch, `init.py`);
2. rotation, translation and shape against the torso markers, the limbs still in rest pose;
3. all markers, all free joints, with a wide robust scale, then the final scale;
4. optionally the shape against a few frames' point clouds (markers fix the skeleton,
   the surface fixes girth), then a short re-fit of the whole sequence with that shape.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from dynahuman_tools.track import init
from dynahuman_tools.track.config import TUNED_FPS, TrackConfig
from dynahuman_tools.track.fit import BodyFit, Motion, Observations, Smoothing
from dynahuman_tools.track.io import MarkerTrack, Scan
from dynahuman_tools.track.kinematics import FitBody
from dynahuman_tools.track.losses import ScanCorrespondences

# Step 1 couples frames in frame units, as tuned at 30 fps whatever the capture's rate, and
# quadratically: a coarse fit from the rest pose needs that coupling to carry good frames
# over ambiguous ones, and step 2 undoes what it over-smooths. In physical units, at 10 fps
# (81× less coupling), step 2 ended at 31–34 mm MPJPE instead of 17–20 mm on issue 18's
# fast swing (3 seeds).
STEP1_SMOOTHING = Smoothing(TUNED_FPS, robust=False)


@dataclass
class Step1Result:
    motion: Motion
    shape: Tensor
    terms: dict[str, float]


def rest_markers(fit_body: FitBody, shape: Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Markers [K, 3] and root joint [3] of the zero pose with zero translation."""
    with torch.no_grad():
        rest = fit_body.rest_state(shape.reshape(1, -1))
        rotations = torch.eye(3).expand(1, fit_body.num_joints, 3, 3)
        joints, transforms = fit_body.transforms(rotations, rest, torch.zeros(1, 3))
        return fit_body.markers(transforms, rest)[0].double().numpy(), joints[0, 0].double().numpy()


def initial_motion(fit_body: FitBody, track: MarkerTrack, names: list[str], shape: Tensor) -> Motion:
    """Rest pose per frame, rigidly aligned to that frame's torso markers."""
    markers, root = rest_markers(fit_body, shape)
    rotations, transl = init.initial_global(track.positions.astype(np.float64), track.confidence,
                                            markers, names, root)
    local = np.zeros((len(rotations), fit_body.num_joints, 3))
    return Motion(rotations, local, transl)


def fit_step1(fit_body: FitBody, free: Tensor, config: TrackConfig, track: MarkerTrack,
              names: list[str], key_scans: dict[int, Scan]) -> Step1Result:
    """Fit the sequence of `track` (rows = frames); `key_scans` maps row → scan for the
    shape refinement (may be empty)."""
    shape = fit_body.body.default_shape().detach()
    motion = initial_motion(fit_body, track, names, shape)
    obs = Observations(torch.from_numpy(track.positions), torch.from_numpy(track.confidence))
    fit = BodyFit(fit_body, free, config, motion, shape, obs, smoothing=STEP1_SMOOTHING)
    torso = torch.tensor([float(n in init.TORSO_MARKERS) for n in names])
    fit.solve(config.step1_global_iterations, optimize_shape=True, optimize_pose=False,
              marker_scale=1.0, marker_mask=torso)
    # Coarse to fine: the rest pose can be far from the markers (an arm half a metre off),
    # where a tight robust scale would see no gradient.
    # The temporal terms couple all frames and slow L-BFGS down: they join at the end.
    third = config.step1_iterations // 3
    fit.solve(third, optimize_shape=True, marker_scale=1.0, smooth=False)
    fit.solve(third, optimize_shape=True, marker_scale=config.marker_scale_step1, smooth=False)
    terms = fit.solve(config.step1_iterations - 2 * third, optimize_shape=True)
    shape = fit.bounded_shape().detach()[0]
    if key_scans and config.shape_points_frames > 0:
        shape = refine_shape(fit_body, free, config, fit.motion(), shape, track, key_scans)
        fit = BodyFit(fit_body, free, config, fit.motion(), shape, obs, smoothing=STEP1_SMOOTHING)
        terms = fit.solve(config.shape_points_iterations)
    return Step1Result(fit.motion(), shape, terms)


def refine_shape(fit_body: FitBody, free: Tensor, config: TrackConfig, motion: Motion, shape: Tensor,
                 track: MarkerTrack, key_scans: dict[int, Scan]) -> Tensor:
    """[S] shape refitted with the poses of the `key_scans` rows to their markers and scans."""
    rows = np.array(sorted(key_scans))
    obs = Observations(torch.from_numpy(track.positions[rows]), torch.from_numpy(track.confidence[rows]),
                       ScanCorrespondences([key_scans[r] for r in rows], config.max_point_distance))
    fit = BodyFit(fit_body, free, config, motion.take(rows), shape, obs, smoothing=None)
    rounds = 2
    for _ in range(rounds):
        fit.update_correspondences()
        fit.solve(config.shape_points_iterations // rounds, optimize_shape=True, use_points=True)
    return fit.bounded_shape().detach()[0]


def key_frame_rows(has_scan: np.ndarray, count: int) -> np.ndarray:
    """Up to `count` rows with a scan, spread evenly over the sequence."""
    rows = np.flatnonzero(has_scan)
    if len(rows) <= count:
        return rows
    return rows[np.round(np.linspace(0, len(rows) - 1, count)).astype(int)]
