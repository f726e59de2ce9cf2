"""One chunk of the cloth fit: per-frame canonical displacements d [F, V, 3].

Displacements are added in canonical space before skinning, and skinning is linear, so the
posed body is `y_fv = b_fv + A_fv d_fv` with `b` the posed body without cloth and
`A_fv = Σ_j w_vj R_fj` the LBS-blended joint rotations (pose correctives, SMPL-X's, live in
`b`). With the correspondences of a round held fixed, the energy

    Σ_f Σ_v (y_fv − data_fv)ᵀ M_fv (…)                 point-to-plane, both directions
    + smooth ‖L d_f‖² + temporal ‖d_f − d_{f−1}‖²       Laplacian of the canonical field, time
    + zero ‖d_fv‖² (unsupported) + damping ‖d‖²         no evidence → no cloth
    + magnitude (|d_fv| − max_offset)² (beyond the bound)

is quadratic in d, so each round is one sparse linear solve (Jacobi-preconditioned
conjugate gradients over all frames of the chunk at once); rounds re-pair the points and
re-weight them (IRLS with a shrinking robust scale). The result is clamped to
|d| ≤ max_offset and is zero outside the `free` vertices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import torch
from torch import Tensor

from dynahuman_tools.body.uv_maps import vertex_normals
from dynahuman_tools.deform.config import DeformConfig
from dynahuman_tools.deform.laplacian import restricted
from dynahuman_tools.deform.support import FramePairs, ScanIndex, cloud_residual, frame_pairs
from dynahuman_tools.track.io import Scan


@dataclass
class ChunkFit:
    """displacement [F, V, 3] (m, canonical); supported [F, V] bool; error_before / error_after
    [F] median |point-to-plane| distance of the cloud to the body (m, NaN without a cloud);
    without_points [F] bool."""

    displacement: np.ndarray
    supported: np.ndarray
    error_before: np.ndarray
    error_after: np.ndarray
    without_points: np.ndarray


def blend_rotations(lbs_weights: Tensor, transforms: Tensor) -> Tensor:
    """[V, J] weights, [F, J, 4, 4] canonical → posed transforms → [F, V, 3, 3] Σ_j w_vj R_fj."""
    rotations = transforms[..., :3, :3].reshape(transforms.shape[0], transforms.shape[1], 9)
    blended = torch.einsum("vj,fjk->fvk", lbs_weights.to(rotations.dtype), rotations)
    return blended.reshape(transforms.shape[0], -1, 3, 3)


def fit_displacements(base: Tensor, rotations: Tensor, faces: Tensor, scans: list[Scan | None],
                      free: np.ndarray, bilaplacian: sp.csr_matrix, config: DeformConfig, *,
                      temporal: bool = True) -> ChunkFit:
    """Fit displacements for F frames: `base` [F, V, 3] posed body without them, `rotations`
    [F, V, 3, 3] (`blend_rotations`), one cloud or None per frame, `free` [V] bool the
    vertices allowed to move, `bilaplacian` [V, V] LᵀL of the mesh (`laplacian.bilaplacian`).
    A frame without a cloud follows its neighbours (temporal term)."""
    base = base.detach().float()
    rotations = rotations.detach().float()
    frames, num = base.shape[:2]
    free = np.asarray(free, bool)
    index = [None if s is None or len(s.points) == 0 else ScanIndex(s) for s in scans]
    has_scan = np.array([i is not None for i in index])
    # The solve runs over the free vertices only, vertex-major ([N, F, 3]), so the sparse
    # Laplacian products read contiguous rows.
    rows = torch.from_numpy(np.flatnonzero(free))
    smooth = restricted(bilaplacian, free)
    a_free = rotations[:, rows].transpose(0, 1).contiguous()
    x = torch.zeros(len(rows), frames, 3)
    d = torch.zeros(frames, num, 3)
    scales = np.geomspace(config.robust_scale_start, config.robust_scale, max(config.rounds, 1))
    error_before = None
    supported = np.zeros((frames, num), bool)
    for scale in scales:
        pairs = _pair_frames(base, rotations, d, faces, index, config, float(scale))
        if error_before is None:
            error_before = _residuals(pairs)
        supported = np.stack([np.zeros(num, bool) if p is None else p.supported for p in pairs])
        system = _normal_equations(base[:, rows].transpose(0, 1), a_free, x, pairs, rows,
                                   supported[:, free].T, has_scan, smooth, config,
                                   temporal)
        x = _conjugate_gradients(system, x, config.cg_iterations)
        d = _scatter(x, rows, frames, num)
    x = clamp_magnitude(x, config.max_offset)
    d = _scatter(x, rows, frames, num)
    vertices = posed(base, rotations, d)
    normals = vertex_normals(vertices, faces)
    error_after = np.array([np.nan if s is None else cloud_residual(
        vertices[f].double().numpy(), normals[f].double().numpy(), s, config.max_distance)
        for f, s in enumerate(index)], dtype=np.float32)
    return ChunkFit(d.numpy().astype(np.float32), supported, error_before, error_after, ~has_scan)


def _scatter(x: Tensor, rows: Tensor, frames: int, num: int) -> Tensor:
    """[N, F, 3] free-vertex values → [F, V, 3] with zeros elsewhere."""
    d = torch.zeros(frames, num, 3)
    d[:, rows] = x.transpose(0, 1)
    return d


def clamp_magnitude(d: Tensor, bound: float) -> Tensor:
    """[..., 3] vectors scaled down to length ≤ `bound`."""
    length = d.norm(dim=-1, keepdim=True)
    return d * (bound / length.clamp_min(bound))


def posed(base: Tensor, rotations: Tensor, d: Tensor) -> Tensor:
    """[F, V, 3] skinned displaced body b + A d."""
    return base + torch.einsum("fvab,fvb->fva", rotations, d)


def _pair_frames(base, rotations, d, faces, index, config, scale) -> list[FramePairs | None]:
    vertices = posed(base, rotations, d)
    normals = vertex_normals(vertices, faces)
    out = []
    for f, scan in enumerate(index):
        out.append(None if scan is None else frame_pairs(
            vertices[f].double().numpy(), normals[f].double().numpy(), scan,
            max_distance=config.max_distance, min_normal_cos=config.min_normal_cos, scale=scale))
    return out


def _residuals(pairs: list[FramePairs | None]) -> np.ndarray:
    return np.array([np.nan if p is None else p.residual for p in pairs], dtype=np.float32)


@dataclass
class _System:
    """H x = rhs over the free vertices, vertex-major [N, F, 3]: per-vertex 3×3 blocks
    + smooth LᵀL (per frame) + temporal DᵀD (per vertex, across frames)."""

    blocks: Tensor  # [N, F, 3, 3]
    rhs: Tensor  # [N, F, 3]
    preconditioner: Tensor  # [N, F, 3, 3] inverse of H's 3×3 block diagonal
    bilaplacian: Tensor  # [N, N] sparse
    smooth: float
    temporal: float

    def apply(self, x: Tensor) -> Tensor:
        num, frames = x.shape[:2]
        y = (self.blocks @ x[..., None])[..., 0]
        y += self.smooth * (self.bilaplacian @ x.reshape(num, frames * 3)).reshape(num, frames, 3)
        if self.temporal and frames > 1:
            step = self.temporal * (x[:, 1:] - x[:, :-1])
            y[:, :-1] -= step
            y[:, 1:] += step
        return y

    def precondition(self, r: Tensor) -> Tensor:
        return (self.preconditioner @ r[..., None])[..., 0]


def _normal_equations(base: Tensor, rotations: Tensor, x: Tensor, pairs: list[FramePairs | None],
                      rows: Tensor, supported: np.ndarray, has_scan: np.ndarray,
                      smooth: tuple[Tensor, Tensor], config: DeformConfig, temporal: bool) -> _System:
    """Assemble the round's quadratic (module docstring) around the current `x`; `base`
    [N, F, 3], `rotations` [N, F, 3, 3], `x` [N, F, 3], `supported` [N, F] of the free rows."""
    num, frames = x.shape[:2]
    matrix = torch.zeros(num, frames, 3, 3)
    vector = torch.zeros(num, frames, 3)
    for f, p in enumerate(pairs):
        if p is not None:
            matrix[:, f] = torch.from_numpy(p.matrix[rows.numpy()]).float()
            vector[:, f] = torch.from_numpy(p.vector[rows.numpy()]).float()
    at = rotations.transpose(-1, -2)
    blocks = at @ matrix @ rotations
    rhs = (at @ (vector - (matrix @ base[..., None])[..., 0])[..., None])[..., 0]
    diagonal = torch.full((num, frames), config.damping)
    unsupported = ~supported & has_scan[None]
    diagonal += config.zero_weight * torch.from_numpy(unsupported).float()
    length = x.norm(dim=-1)
    beyond = (length > config.max_offset).float()
    diagonal += config.magnitude_weight * beyond
    pull = config.magnitude_weight * config.max_offset * beyond / length.clamp_min(1e-12)
    rhs = rhs + pull[..., None] * x
    eye = torch.eye(3)
    blocks = blocks + diagonal[..., None, None] * eye
    temporal_weight = config.temporal_weight if temporal and frames > 1 else 0.0
    neighbours = torch.full((frames,), 2.0)
    if frames > 1:
        neighbours[0] = neighbours[-1] = 1.0
    bilaplacian, lap_diagonal = smooth
    jacobi = blocks + (config.smooth_weight * lap_diagonal[:, None, None, None]
                       + temporal_weight * neighbours[None, :, None, None]) * eye
    return _System(blocks, rhs, torch.linalg.inv(jacobi), bilaplacian, config.smooth_weight,
                   temporal_weight)


def _conjugate_gradients(system: _System, x: Tensor, iterations: int) -> Tensor:
    """Preconditioned conjugate gradients on `system`, from `x`."""
    residual = system.rhs - system.apply(x)
    z = system.precondition(residual)
    direction = z
    rz = (residual * z).sum()
    for _ in range(iterations):
        if rz <= 0:
            break
        h_dir = system.apply(direction)
        alpha = rz / (direction * h_dir).sum().clamp_min(1e-30)
        x = x + alpha * direction
        residual = residual - alpha * h_dir
        z = system.precondition(residual)
        rz_next = (residual * z).sum()
        direction = z + (rz_next / rz) * direction
        rz = rz_next
    return x
