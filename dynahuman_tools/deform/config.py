"""Weights, bounds and iteration counts of `dyna deform` (saved in the stage record).

Every energy term is a sum over vertices of squared metres, with the data terms normalised
so that a vertex seen by the point cloud carries a weight of about 1 per direction
(body → scan and scan → body); the other weights compare directly with that.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields


@dataclass(frozen=True)
class DeformConfig:
    """Parameters of `dyna deform`.

    Chunks
        chunk_frames / chunk_overlap: frames per stage unit and the frames neighbouring
        units share (blended with linear ramps).
    Data
        points_per_frame: point-cloud points sampled per frame.
        max_distance: pairs farther apart than this (m) are dropped; a vertex without a
            pair is not supported by the point cloud.
        min_normal_cos: pairs whose normals make a larger angle are dropped (opposite
            sides of thin parts, hull bridges). Strict (25°): on the demo capture the
            visual hull lies ~1 cm outside the cloth over concave parts of the torso, where
            its normals tilt away from the body's; 0.5 let those pull the cloth out
            (garment p90 6.3 mm vs 3.0 mm at 0.9).
        robust_scale_start / robust_scale: Geman–McClure scale (m) of the point-to-plane
            terms, changed geometrically over the rounds (equal: no annealing; a coarse
            2 cm start locked the fit onto those hull bridges).
        rounds / cg_iterations: correspondence updates × conjugate-gradient iterations.
    Regularisers
        smooth_weight: ‖L d‖² with the uniform Laplacian L of the body mesh (canonical).
        temporal_weight: ‖d_f − d_{f−1}‖² between neighbouring frames.
        zero_weight: ‖d‖² on vertices the point cloud does not support.
        damping: ‖d‖² everywhere (keeps the tangential directions, which point-to-plane
            terms do not see, near zero).
        max_offset / magnitude_weight: (|d| − max_offset)² beyond the bound (m) during the
            solve; the result is then clamped to |d| ≤ max_offset.
    Hair
        head_bone / head_weight: vertices whose LBS weight on the head bone and its
        descendants exceeds `head_weight` get the static hair displacement (fitted once
        on the first frame with a point cloud) and no cloth displacement.
    """

    chunk_frames: int = 20
    chunk_overlap: int = 4

    points_per_frame: int = 30000
    max_distance: float = 0.04
    min_normal_cos: float = 0.9
    robust_scale_start: float = 0.004
    robust_scale: float = 0.004
    rounds: int = 4
    cg_iterations: int = 60

    smooth_weight: float = 0.5
    temporal_weight: float = 1.0
    zero_weight: float = 1.0
    damping: float = 1e-3
    max_offset: float = 0.04
    magnitude_weight: float = 10.0

    head_bone: str = "head"
    head_weight: float = 0.5
    seed: int = 0

    def __post_init__(self):
        if self.chunk_frames < 2:
            raise ValueError(f"chunk_frames={self.chunk_frames} must be at least 2")
        if self.chunk_overlap < 1 or self.chunk_overlap * 2 > self.chunk_frames:
            raise ValueError(
                f"chunk_overlap={self.chunk_overlap} must lie in [1, chunk_frames/2] "
                f"(chunk_frames={self.chunk_frames})"
            )
        if self.max_offset <= 0:
            raise ValueError(f"max_offset={self.max_offset} must be positive (metres)")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> DeformConfig:
        """The config from a stage record; unknown keys are refused, missing ones defaulted."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown deform parameters {unknown}; known: {sorted(known)}")
        return cls(**values)
