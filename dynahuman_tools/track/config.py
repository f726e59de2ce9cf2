"""All weights and iteration counts of the three tracking steps (saved in the stage record).

Every data term is a mean of (robust) squared metres (markers, points), every prior one of
squared radians, and every smoothness term a time scale τ⁴ (s⁴) times a mean of robust squared
accelerations (m²/s⁴, rad²/s⁴), i.e. of squared lengths τ²·a: the weights compare directly,
and the smoothing is the same in seconds at any frame rate. The objective is scaled by
`objective_scale` only to keep L-BFGS's tolerances away from float32 noise.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

# The smoothness weights were tuned in frame units at 30 fps (1 for joints and translation
# per frame², 0.05 for the root rotation matrix rows): τ = (weight)^¼ / 30 s keeps them.
TUNED_FPS = 30.0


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
        smooth_joints, smooth_transl, smooth_root: time scales τ (s) of the temporal terms,
        on the accelerations a of the posed joints (m/s²), of the translation (m/s²) and of
        the root rotation (rad/s²: ‖R̈‖_F/√2, i.e. √(θ̈² + θ̇⁴) for a turn by θ about a fixed
        axis), computed with the dataset's fps. Each term is τ⁴ · mean ρ(‖a‖²): τ²·a is a
        length (an angle) weighed against the data residuals, the same at any frame rate
        (the frame-unit weights used before smoothed a 15 fps capture 16× harder than a
        30 fps one). The defaults are those frame-unit weights as tuned at 30 fps.
        accel_scale / root_accel_scale: Charbonnier scale of those terms (m/s², rad/s²), the
        boundary between jitter and motion: below it accelerations are smoothed
        quadratically, above it their pull grows only linearly and real fast motion is left
        to the data terms. 10 m/s² (about 1 g): the jitter left in a smoothed fit is a few
        m/s², a walking hand reaches ~15, wrists swinging ±35° at 2.5 Hz 45–70.
    Steps 2 and 3 (markers + point clouds)
        point_scale: Geman–McClure scale (m) of the point-to-plane terms.
        points_weight: weight of each direction (scan→body, body→scan).
        max_point_distance: correspondences farther than this (m) are dropped.
        step2_rounds / step2_iterations: correspondence updates × L-BFGS iterations each.
        step2_batch: frames per step-2 unit (solved together, independently per frame).
        restart_ratio / restart_margin / restart_passes: a step-2 frame whose mean marker
        distance exceeds both restart_ratio × and restart_margin (m) + its better neighbour's
        is re-solved from its neighbours' poses, keeping the lower objective; restart_passes
        rounds (0: off). Issue 18's fast swings left 41–50 mm frames between 10–15 mm ones.
        restart_far / restart_wide_iterations: such a frame, and one with a marker farther
        than restart_far (m), is also re-solved from where it is with step 1's wide robust
        scales, restart_wide_iterations each (at 30 fps an arm stayed flipped over 20 frames,
        wrists 20 cm off, without standing out from its neighbours).
        step3_rounds / step3_iterations: the same for step 3.
        chunk_frames / chunk_overlap: step-3 chunks and their overlap (frames).
    The step-3 guard (step 3 must keep step 2's fit, `guard.py`)
        guard_ratio / guard_margin: a frame's step-3 marker or point residual may reach
        max(guard_ratio × its step-2 value, step-2 value + guard_margin (m)).
        guard_retries / guard_relax: frames above it are re-solved up to `guard_retries`
        times, their temporal weights × `guard_relax` each time, then take step 2's pose.
    Flagged frames (`frames_flagged` in body.npz)
        flag_mads: a frame is flagged when its final residual exceeds the median by this
        many (normal-scaled) median absolute deviations over the frames, and also
        flag_floor_markers / flag_floor_points (m).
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
    smooth_joints: float = 1.0 / TUNED_FPS
    smooth_transl: float = 1.0 / TUNED_FPS
    smooth_root: float = (0.05 * 2 / 3) ** 0.25 / TUNED_FPS  # rows' mean → ‖·‖_F²/2: × 2/3
    accel_scale: float = 10.0
    root_accel_scale: float = 20.0

    point_scale: float = 0.03
    points_weight: float = 0.5
    max_point_distance: float = 0.1
    step2_rounds: int = 3
    step2_iterations: int = 15
    step2_batch: int = 60
    restart_ratio: float = 1.3
    restart_margin: float = 0.003
    restart_passes: int = 8
    restart_far: float = 0.1
    restart_wide_iterations: int = 50
    step3_rounds: int = 2
    step3_iterations: int = 15
    chunk_frames: int = 120
    chunk_overlap: int = 20
    guard_ratio: float = 1.25
    guard_margin: float = 0.003
    guard_retries: int = 3
    guard_relax: float = 0.1
    flag_mads: float = 5.0
    flag_floor_markers: float = 0.03
    flag_floor_points: float = 0.012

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
