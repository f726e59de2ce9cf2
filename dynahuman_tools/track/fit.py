"""The body-fitting problem shared by the three steps: parameters, objective, L-BFGS.

Parameters per frame: the global rotation as a small axis-angle `delta` applied to a fixed
base rotation (`R = exp(delta) R_base`, so a person turning round never crosses the
axis-angle singularity at π), the local axis-angles of the free joints, the translation;
optionally one shape for all frames. Smoothness acts on the accelerations (per second², from
the capture's frame rate) of posed joints, translation and root rotation matrices, which are
continuous whatever the rotation's size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation
from torch import Tensor

from dynahuman_tools.body.lbs import axis_angle_to_matrix
from dynahuman_tools.track import losses, priors
from dynahuman_tools.track.config import TrackConfig
from dynahuman_tools.track.kinematics import FitBody


@dataclass
class Motion:
    """Per-frame body state: root [F, 3, 3] rotation matrices, local [F, J, 3] axis-angles
    (joint 0 unused), transl [F, 3]. float64 numpy."""

    root: np.ndarray
    local: np.ndarray
    transl: np.ndarray

    @classmethod
    def from_pose(cls, pose: np.ndarray, transl: np.ndarray) -> Motion:
        """From a file's pose [F, J, 3] (joint 0 = global axis-angle) and transl [F, 3]."""
        local = np.array(pose, dtype=np.float64)
        root = Rotation.from_rotvec(local[:, 0]).as_matrix()
        local[:, 0] = 0.0
        return cls(root, local, np.array(transl, dtype=np.float64))

    def pose(self) -> np.ndarray:
        """[F, J, 3] axis-angle pose in the `BodyModel` convention."""
        pose = self.local.copy()
        pose[:, 0] = Rotation.from_matrix(self.root).as_rotvec()
        return pose

    def take(self, rows: np.ndarray) -> Motion:
        return Motion(self.root[rows], self.local[rows], self.transl[rows])

    def put(self, rows: np.ndarray, other: Motion) -> Motion:
        """A copy with `rows` replaced by `other`'s frames (one per row)."""
        root, local, transl = self.root.copy(), self.local.copy(), self.transl.copy()
        root[rows], local[rows], transl[rows] = other.root, other.local, other.transl
        return Motion(root, local, transl)


@dataclass
class Observations:
    """What a batch of frames is fitted to: markers [B, K, 3] with confidence [B, K], and
    optionally the frames' scans (`losses.ScanCorrespondences`)."""

    markers: Tensor
    confidence: Tensor
    scans: losses.ScanCorrespondences | None = None


@dataclass(frozen=True)
class Smoothing:
    """The temporal terms of a fit of consecutive frames sampled at `fps` (Hz).

    relax: [F] factors on the temporal weights per frame (None: all 1). An acceleration
    sample spans three frames and takes the smallest of their factors, so relaxing a frame
    lowers every term its pose appears in.
    robust: Charbonnier on the accelerations (`accel_scale`); False: quadratic (step 1).
    """

    fps: float
    relax: np.ndarray | None = None
    robust: bool = True

    def sample_weights(self, frames: int) -> Tensor | None:
        """[frames − 2] weights of the acceleration samples (centred on frames 1..F−2), or None."""
        if self.relax is None or frames < 3:
            return None
        relax = np.asarray(self.relax, dtype=np.float64)
        return torch.tensor(np.minimum(np.minimum(relax[:-2], relax[1:-1]), relax[2:]), dtype=torch.float32)


class BodyFit:
    """Fit `motion` (and optionally `shape`) of B frames to `observations`.

    smoothing: the frames are consecutive and these temporal terms apply; None: each
    frame is independent (they are still solved together, as one batch).
    hold: [B] bool frames that keep their pose (they still enter the temporal terms, so
    the others join them smoothly).
    """

    def __init__(self, fit_body: FitBody, free: Tensor, config: TrackConfig, motion: Motion,
                 shape: Tensor, observations: Observations, *, smoothing: Smoothing | None,
                 hold: np.ndarray | None = None):
        self.fit_body = fit_body
        self.free = free
        self.config = config
        self.obs = observations
        self.smoothing = smoothing
        self.hold = None if hold is None or not np.any(hold) else torch.from_numpy(np.asarray(hold, bool))
        dtype = torch.float32
        self.root_base = torch.tensor(motion.root, dtype=dtype)
        self.delta = torch.zeros(len(motion.root), 3, dtype=dtype, requires_grad=True)
        self.local = torch.tensor(motion.local[:, free.numpy()], dtype=dtype).requires_grad_(True)
        self.transl = torch.tensor(motion.transl, dtype=dtype).requires_grad_(True)
        self.shape = shape.detach().clone().reshape(1, -1).requires_grad_(True)
        self.default_shape = fit_body.body.default_shape().detach()
        self.bounds = priors.shape_bounds(fit_body.body)
        self._rest = None
        self._num_joints = fit_body.num_joints

    # ---- state ----------------------------------------------------------------------------
    def rest(self, optimize_shape: bool):
        if optimize_shape:
            return self.fit_body.rest_state(self.bounded_shape())
        if self._rest is None:
            with torch.no_grad():
                self._rest = self.fit_body.rest_state(self.bounded_shape())
        return self._rest

    def bounded_shape(self) -> Tensor:
        """[1, S] the shape inside the model's valid range (zero gradient outside it)."""
        return self.shape if self.bounds is None else self.shape.clamp(*self.bounds)

    def rotations(self) -> Tensor:
        """[B, J, 3, 3] local rotations with the global rotation at joint 0."""
        batch = self.local.shape[0]
        mats = torch.eye(3, dtype=self.local.dtype).expand(batch, self._num_joints, 3, 3)
        mats = mats.index_copy(1, self.free, axis_angle_to_matrix(self.local))
        root = axis_angle_to_matrix(self.delta) @ self.root_base
        return mats.index_copy(1, torch.zeros(1, dtype=torch.long), root[:, None])

    def motion(self) -> Motion:
        with torch.no_grad():
            root = (axis_angle_to_matrix(self.delta) @ self.root_base).double().numpy()
            local = np.zeros((len(root), self._num_joints, 3))
            local[:, self.free.numpy()] = self.local.double().numpy()
            transl = self.transl.double().numpy()
        return Motion(nearest_rotation(root), local, transl)

    # ---- objective --------------------------------------------------------------------------
    def frame_terms(self, *, optimize_shape: bool, marker_scale: float, use_points: bool,
                    marker_mask: Tensor | None = None) -> tuple[dict[str, Tensor], Tensor, Tensor]:
        """The per-frame terms ({name: [B]}), the posed joints [B, J, 3] and root rotations [B, 3, 3]."""
        cfg = self.config
        rest = self.rest(optimize_shape)
        rotations = self.rotations()
        joints, transforms = self.fit_body.transforms(rotations, rest, self.transl)
        markers = self.fit_body.markers(transforms, rest)
        confidence = self.obs.confidence if marker_mask is None else self.obs.confidence * marker_mask
        parts = {"markers": losses.marker_term(markers, self.obs.markers, confidence, marker_scale)}
        parts["pose_prior"] = cfg.pose_prior * priors.pose_prior(self.local)
        parts["joint_limit"] = cfg.joint_limit_weight * priors.joint_limit(self.local, cfg.joint_limit)
        if use_points and self.obs.scans is not None:
            points, normals = self.fit_body.surface(transforms, rest)
            to_scan, to_body = self.obs.scans.terms(points, normals, cfg.point_scale)
            parts["points"] = cfg.points_weight * (to_scan + to_body)
        return parts, joints, rotations[:, 0]

    def frame_objective(self, *, use_points: bool) -> np.ndarray:
        """[B] each frame's objective without the temporal terms (at the final marker scale):
        what decides between two fits of the same frame."""
        with torch.no_grad():
            parts, _, _ = self.frame_terms(optimize_shape=False, marker_scale=self.config.marker_scale,
                                           use_points=use_points)
            return sum(parts.values()).double().numpy()

    def marker_distances(self) -> np.ndarray:
        """[B, K] distances (m) of the body's markers to the observed ones."""
        with torch.no_grad():
            rest = self.rest(False)
            _, transforms = self.fit_body.transforms(self.rotations(), rest, self.transl)
            return (self.fit_body.markers(transforms, rest) - self.obs.markers).norm(dim=-1).double().numpy()

    def objective(self, *, optimize_shape: bool, marker_scale: float, use_points: bool,
                  marker_mask: Tensor | None = None, smooth: bool = True) -> tuple[Tensor, dict[str, float]]:
        per_frame, joints, root = self.frame_terms(optimize_shape=optimize_shape, marker_scale=marker_scale,
                                                   use_points=use_points, marker_mask=marker_mask)
        parts = {name: value.mean() for name, value in per_frame.items()}
        if optimize_shape:
            parts["shape_prior"] = self.config.shape_prior * priors.shape_prior(self.shape, self.default_shape)
        if self.smoothing is not None and smooth:
            parts.update(self.temporal_terms(joints, root))
        total = sum(parts.values())
        return total, {k: float(v.detach()) for k, v in parts.items()}

    def temporal_terms(self, joints: Tensor, root: Tensor) -> dict[str, Tensor]:
        """Weighted robust accelerations of the posed joints [B, J, 3] (m/s²), the translation
        (m/s²) and the root rotation matrices [B, 3, 3] (rad/s², see `root_acceleration_values`)."""
        cfg = self.config
        fps = self.smoothing.fps
        weights = self.smoothing.sample_weights(len(joints))
        scale, root_scale = (cfg.accel_scale, cfg.root_accel_scale) if self.smoothing.robust else (math.inf, math.inf)
        return {
            "smooth_joints": cfg.smooth_joints ** 4 * losses.acceleration(joints, fps, scale, weights),
            "smooth_transl": cfg.smooth_transl ** 4 * losses.acceleration(self.transl[:, None], fps, scale, weights),
            "smooth_root": cfg.smooth_root ** 4 * losses.acceleration(
                root_acceleration_values(root), fps, root_scale, weights),
        }

    def solve(self, iterations: int, *, optimize_shape: bool = False, optimize_pose: bool = True,
              marker_scale: float | None = None, use_points: bool = False,
              marker_mask: Tensor | None = None, smooth: bool = True) -> dict[str, float]:
        """Run L-BFGS (strong-Wolfe line search) for `iterations`; return the final terms.

        smooth=False leaves out the temporal terms: frames decouple and converge much
        faster, which is how a fit should start."""
        params = [self.delta, self.transl] + ([self.local] if optimize_pose else [])
        params += [self.shape] if optimize_shape else []
        scale = self.config.marker_scale if marker_scale is None else marker_scale
        optimizer = torch.optim.LBFGS(params, lr=1.0, max_iter=iterations, history_size=20,
                                      tolerance_grad=1e-9, tolerance_change=1e-12,
                                      line_search_fn="strong_wolfe")
        kwargs = dict(optimize_shape=optimize_shape, marker_scale=scale, use_points=use_points,
                      marker_mask=marker_mask, smooth=smooth)

        def closure():
            optimizer.zero_grad()
            total, _ = self.objective(**kwargs)
            total = total * self.config.objective_scale
            total.backward()
            for p in params:  # L-BFGS flattens gradients with view(); index_copy's may be strided
                p.grad = p.grad.contiguous()
            if self.hold is not None:
                for p in (self.delta, self.transl, self.local):
                    if p.grad is not None:
                        p.grad[self.hold] = 0.0
            return total

        if iterations > 0:
            optimizer.step(closure)
        if optimize_shape:
            self._clamp_shape()
        with torch.no_grad():
            _, parts = self.objective(**kwargs)
        return parts

    def update_correspondences(self) -> None:
        """Re-pair the scans with the body as it is now."""
        if self.obs.scans is None:
            return
        with torch.no_grad():
            rest = self.rest(False)
            _, transforms = self.fit_body.transforms(self.rotations(), rest, self.transl)
            points, normals = self.fit_body.surface(transforms, rest)
        self.obs.scans.update(points, normals)

    def _clamp_shape(self) -> None:
        if self.bounds is not None:
            with torch.no_grad():
                self.shape.clamp_(*self.bounds)
        self._rest = None


def blend_motions(a: Motion, b: Motion, weight: np.ndarray) -> Motion:
    """Per frame `(1 − w) a + w b` with weight [F] in [0, 1]: local axis-angles and translations
    linearly, root rotations as the nearest rotation to the blended matrices."""
    w = np.asarray(weight, np.float64)
    root = (1 - w)[:, None, None] * a.root + w[:, None, None] * b.root
    local = (1 - w)[:, None, None] * a.local + w[:, None, None] * b.local
    transl = (1 - w)[:, None] * a.transl + w[:, None] * b.transl
    return Motion(nearest_rotation(root), local, transl)


def root_acceleration_values(root: Tensor) -> Tensor:
    """[B, 3, 3] rotation matrices → [B, 1, 9] values whose acceleration has the norm
    ‖R̈‖_F / √2: for a turn about a fixed axis by θ(t) that is √(θ̈² + θ̇⁴), in rad/s²."""
    return root.reshape(len(root), 1, 9) / math.sqrt(2.0)


def nearest_rotation(matrices: np.ndarray) -> np.ndarray:
    """The nearest rotations to [..., 3, 3] matrices (polar decomposition via SVD)."""
    u, _, vt = np.linalg.svd(matrices)
    d = np.sign(np.linalg.det(u @ vt))
    u[..., :, 2] *= d[..., None]
    return u @ vt
