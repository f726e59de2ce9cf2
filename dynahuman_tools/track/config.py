"""All weights and iteration counts of the three tracking steps (saved in the stage record).

Every loss term is a mean of squared metres (markers, points) or of squared radians /
finite differences (priors, smoothness), so the weights compare directly; the objective
is scaled by `objective_scale` only to keep L-BFGS's tolerances away from float32 noise.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields


@dataclass(frozen=True)
class TrackConfig:
    """Parameters of `dyna track`.

    Inputs
        layout: marker layout of `markers/markers3d.npz` and the body's regressor.
        min_confidence: markers below it count as missing (interpolated over time).
        min_markers: a frame with fewer valid markers is flagged and interpolated whole.
        interpolated_confidence: weight of an interpolated marker, relative to 1.
        points_per_frame: scan points sampled per frame for the point terms.
        surface_spacing: voxel size (m) of the body surface subsample.
    Step 1 (markers over the whole sequence)
        step1_global_iterations, step1_iterations: L-BFGS iterations of the torso-only
        (global rotation, translation, shape) and the full fit.
        marker_scale_step1 / marker_scale: Geman–McClure scale (m) of the marker term.
        shape_prior: weight of ‖shape − default‖².
        shape_points_frames / shape_points_iterations: key frames and iterations of the
        shape refinement against the point clouds that ends step 1 (0 frames: off).
    Priors and smoothness (all steps)
        pose_prior: weight of Σ‖θ_j‖² over the free local joints.
        joint_limit / joint_limit_weight: angle (rad) beyond which a joint's rotation costs
        `joint_limit_weight · (|θ| − limit)²`.
        smooth_joints, smooth_transl, smooth_root: weights of the acceleration of posed
        joints (m), translation (m) and root rotation matrices.
    Steps 2 and 3 (markers + point clouds)
        point_scale: Geman–McClure scale (m) of the point-to-plane terms.
        points_weight: weight of each direction (scan→body, body→scan).
        max_point_distance: correspondences farther than this (m) are dropped.
        step2_rounds / step2_iterations: correspondence updates × L-BFGS iterations each.
        step2_batch: frames per step-2 unit (solved together, independently per frame).
        step3_rounds / step3_iterations: the same for step 3.
        chunk_frames / chunk_overlap: step-3 chunks and their overlap (frames).
    """

    layout: str = "coco17_feet"
    min_confidence: float = 0.2
    min_markers: int = 6
    interpolated_confidence: float = 0.3
    points_per_frame: int = 1500
    surface_spacing: float = 0.035

    step1_global_iterations: int = 30
    step1_iterations: int = 150
    marker_scale_step1: float = 0.1
    marker_scale: float = 0.05
    shape_prior: float = 1e-4
    shape_points_frames: int = 6
    shape_points_iterations: int = 30

    pose_prior: float = 2e-6
    joint_limit: float = 2.6
    joint_limit_weight: float = 1.0
    smooth_joints: float = 1.0
    smooth_transl: float = 1.0
    smooth_root: float = 0.05

    point_scale: float = 0.03
    points_weight: float = 0.5
    max_point_distance: float = 0.1
    step2_rounds: int = 3
    step2_iterations: int = 15
    step2_batch: int = 60
    step3_rounds: int = 2
    step3_iterations: int = 15
    chunk_frames: int = 120
    chunk_overlap: int = 20

    objective_scale: float = 1e4
    seed: int = 0

    def __post_init__(self):
        if self.chunk_overlap < 0 or self.chunk_overlap * 2 > self.chunk_frames:
            raise ValueError(
                f"chunk_overlap={self.chunk_overlap} must lie in [0, chunk_frames/2] "
                f"(chunk_frames={self.chunk_frames})"
            )
        if self.step2_batch < 1:
            raise ValueError(f"step2_batch={self.step2_batch} must be at least 1")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> TrackConfig:
        """The config from a stage record; unknown keys are refused, missing ones defaulted."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown track parameters {unknown}; known: {sorted(known)}")
        return cls(**values)
