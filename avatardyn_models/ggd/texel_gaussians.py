"""Texel-aligned Gaussians: one 3D Gaussian per texel-list entry of a `TexelMap`, on the posed body.

For texel n on triangle f with barycentrics b (see `dynahuman_tools.body.texel_map`):

- position  x = LBS(canonical texel point + δ). Skinning each *vertex* and then
  interpolating, plus the texel's blended transform applied to δ, is what is computed:
  ``x = Σ_k b_k v_k + A_n δ`` with ``v_k`` the posed vertices (body correctives and cloth
  included) and ``A_n = Σ_j w̄_nj T_j[:3,:3]``, ``w̄_n = Σ_k b_k w_k`` the texel's LBS
  weights. It equals skinning the canonical point with the texel weights up to the
  second-order term of the weights' variation across the triangle, and puts δ = 0 exactly
  on the posed surface.
- rotation  q = q_frame ⊗ q_pred: the texel's posed tangent frame (columns: the UV
  u-direction projected into the triangle's plane, n × t, the triangle normal) times the
  predicted local rotation.
- scale     s = exp(log_scale) · footprint (the world edge length a texel covers). No
  floor here: trained on renders where a texel is under a pixel, the decoder may make
  s ≪ footprint, which gaps when seen larger; `dyna view` floors the scales along the
  surface for display only (avatardyn_models/viewer/stream.py), so training renders and the
  exported .ply stay the decoder's own.
- opacity   sigmoid(logit); colour sigmoid(logit) RGB.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from avatardyn_models.gaussians import Gaussians
from dynahuman_tools.body.texel_map import TexelMap

PARAM_CHANNELS = {"offset": 3, "rotation": 4, "log_scale": 3, "opacity": 1, "color": 3}
NUM_PARAM_CHANNELS = sum(PARAM_CHANNELS.values())


@dataclass
class TexelParams:
    """Per-texel Gaussian parameters before the body is applied (B frames, N texels).

    offset [B,N,3] δ in canonical space (meters); rotation [B,N,4] local quaternion (w,x,y,z,
    any length) in the tangent frame; log_scale [B,N,3] log of the scale in footprints
    along the frame's axes; opacity_logit [B,N]; color_logit [B,N,3].
    """

    offset: Tensor
    rotation: Tensor
    log_scale: Tensor
    opacity_logit: Tensor
    color_logit: Tensor


def quat_multiply(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product a ⊗ b of [..., 4] (w, x, y, z) quaternions."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], -1)


def rotmat_to_quat(R: Tensor) -> Tensor:
    """[..., 3, 3] rotation matrices → [..., 4] unit quaternions (w, x, y, z), w ≥ 0.

    Shepperd's method: of the four candidate formulas, each entry uses the one with the
    largest denominator, so it stays accurate near 180° rotations.
    """
    m = R.reshape(-1, 3, 3)
    m00, m11, m22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    trace = torch.stack([m00 + m11 + m22, m00 - m11 - m22, -m00 + m11 - m22, -m00 - m11 + m22], -1)
    best = trace.argmax(-1)
    d = (1.0 + trace.gather(1, best[:, None])[:, 0]).clamp_min(1e-12).sqrt() * 2.0  # 4·|comp|
    s21, s12 = m[:, 2, 1], m[:, 1, 2]
    s02, s20 = m[:, 0, 2], m[:, 2, 0]
    s10, s01 = m[:, 1, 0], m[:, 0, 1]
    candidates = torch.stack([
        torch.stack([d / 4, (s21 - s12) / d, (s02 - s20) / d, (s10 - s01) / d], -1),
        torch.stack([(s21 - s12) / d, d / 4, (s01 + s10) / d, (s02 + s20) / d], -1),
        torch.stack([(s02 - s20) / d, (s01 + s10) / d, d / 4, (s12 + s21) / d], -1),
        torch.stack([(s10 - s01) / d, (s02 + s20) / d, (s12 + s21) / d, d / 4], -1),
    ], 1)
    q = candidates.gather(1, best[:, None, None].expand(-1, 1, 4))[:, 0]
    q = q * torch.where(q[:, :1] < 0, -1.0, 1.0)
    return torch.nn.functional.normalize(q, dim=-1).reshape(*R.shape[:-2], 4)


class TexelGaussians:
    """Builds per-texel Gaussians of one body topology at one texture resolution.

    tmap: the `TexelMap`; uv [T,2], face_uv [F,3]: the body's UV layout (for the tangent
    direction); lbs_weights [V,J]. Per-texel constants (LBS weights, UV tangents) are
    computed once, on the device and dtype of `lbs_weights`.
    """

    def __init__(self, tmap: TexelMap, uv: Tensor, face_uv: Tensor, lbs_weights: Tensor):
        self.tmap = tmap
        device, dtype = lbs_weights.device, lbs_weights.dtype
        self.texel_weights = tmap.interpolate_texels(lbs_weights)  # [N,J]
        tri = torch.as_tensor(tmap.texel_tri, dtype=torch.long, device=device)
        self._corners = torch.as_tensor(tmap.faces, device=device)[tri]  # [N,3] vertex ids
        tri_uv = uv.to(device, dtype)[face_uv.to(device).long()[tri]]  # [N,3,2]
        duv1, duv2 = tri_uv[:, 1] - tri_uv[:, 0], tri_uv[:, 2] - tri_uv[:, 0]
        det = duv1[:, 0] * duv2[:, 1] - duv2[:, 0] * duv1[:, 1]
        safe = torch.where(det.abs() < 1e-20, torch.ones_like(det), det)
        # dP/du = (e1·Δv2 − e2·Δv1)/det: the posed edges' weights for the u-direction.
        self._tangent_coef = torch.stack([duv2[:, 1], -duv1[:, 1]], -1) / safe[:, None]
        rows = torch.as_tensor(tmap.texel_rows, dtype=torch.long, device=device)
        self._pixels = rows * tmap.resolution + torch.as_tensor(tmap.texel_cols, dtype=torch.long,
                                                               device=device)

    @classmethod
    def for_body(cls, body, resolution: int) -> TexelGaussians:
        """For a `BodyModel` at texture resolution R (texel map cached on disk)."""
        tmap = TexelMap.for_body(body, resolution)
        return cls(tmap, body.uv, body.face_uv, body.lbs_weights.float())

    @property
    def num_texels(self) -> int:
        return self.tmap.num_texels

    @property
    def resolution(self) -> int:
        return self.tmap.resolution

    @property
    def pixels(self) -> Tensor:
        """[N] flat texel-image index (row · R + col) of each texel-list entry."""
        return self._pixels

    def gather(self, image: Tensor) -> Tensor:
        """[B,C,R,R] texel image → [B,N,C] values at the texel-list entries.

        `index_select` on the flattened image: its backward (an index_add) sums the
        entries sharing a texel in a fixed order, where advanced indexing's does not — so
        training steps reproduce bit for bit.
        """
        return image.flatten(2).index_select(2, self._pixels).transpose(1, 2)

    def surface_points(self, vertices: Tensor) -> Tensor:
        """[B,V,3] posed vertices → [B,N,3] texel points on the posed surface."""
        return self.tmap.interpolate_texels(vertices)

    def tangent_frames(self, vertices: Tensor) -> Tensor:
        """[B,V,3] posed vertices → [B,N,3,3] orthonormal right-handed frames, columns
        (tangent along +u, bitangent n × t, outward triangle normal)."""
        p = vertices[:, self._corners]  # [B,N,3,3]
        e1, e2 = p[:, :, 1] - p[:, :, 0], p[:, :, 2] - p[:, :, 0]
        n = torch.nn.functional.normalize(torch.linalg.cross(e1, e2, dim=-1), dim=-1)
        t = e1 * self._tangent_coef[:, :1] + e2 * self._tangent_coef[:, 1:]
        t = t - (t * n).sum(-1, keepdim=True) * n
        degenerate = t.norm(dim=-1, keepdim=True) < 1e-9
        t = torch.where(degenerate, e1 - (e1 * n).sum(-1, keepdim=True) * n, t)
        t = torch.nn.functional.normalize(t, dim=-1)
        return torch.stack([t, torch.linalg.cross(n, t, dim=-1), n], -1)

    def offset_jacobians(self, transforms: Tensor) -> Tensor:
        """[B,J,4,4] joint transforms → [B,N,3,3] blended linear parts A_n that pose δ."""
        return torch.einsum("nj,bjik->bnik", self.texel_weights, transforms[:, :, :3, :3])

    def build(self, params: TexelParams, vertices: Tensor, transforms: Tensor) -> list[Gaussians]:
        """Gaussians of B frames (see the module docstring); differentiable in `params`.

        vertices [B,V,3] posed (clothed) vertices; transforms [B,J,4,4] from the body's
        forward pass → one `Gaussians` of N entries per frame.
        """
        A = self.offset_jacobians(transforms)
        means = self.surface_points(vertices) + (A @ params.offset[..., None])[..., 0]
        frames = self.tangent_frames(vertices)
        quats = quat_multiply(rotmat_to_quat(frames), params.rotation)
        scales = params.log_scale.exp() * self.tmap.footprint(vertices)[..., None]
        opacities = params.opacity_logit.sigmoid()
        colors = params.color_logit.sigmoid()
        return [Gaussians(means[b], quats[b], scales[b], opacities[b], colors[b])
                for b in range(means.shape[0])]
