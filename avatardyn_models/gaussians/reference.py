"""A slow, obviously correct pure-torch Gaussian renderer: the definition the backends match.

Every pixel is composited against every Gaussian whose 2D footprint can reach it, with
torch autograd for the gradients. Semantics (standard 3DGS, shared by all backends):

- EWA projection: Σ₂ = J W Σ Wᵀ Jᵀ + 0.3·I (the low-pass), J the perspective Jacobian
  at the centre, whose x/z and y/z are clamped to 1.3× the field of view as in 3DGS.
- Gaussians with camera depth z < 0.01 (near plane) are culled.
- Pixel (col, row) sits at (col, row) (OpenCV: pixel centres at integers).
- α = min(0.99, o·exp(−½ dᵀΣ₂⁻¹d)); a contribution with α < 1/255 is skipped.
- Front-to-back in stable depth order (ties keep the input order); a pixel stops before
  the Gaussian that would bring its transmittance below 1e-4.
- Outputs per pixel: C = Σ wᵢ cᵢ, depth = Σ wᵢ zᵢ (divide by alpha for the expected
  depth), alpha = Σ wᵢ, with wᵢ = αᵢ Πⱼ<ᵢ (1 − αⱼ).

The support of a Gaussian is exactly where α ≥ 1/255 (no 3σ cut-off), so the result does
not depend on any tiling. Pixels are processed in blocks, and a block only looks at the
Gaussians whose 3.33σ box (≥ the α ≥ 1/255 region for any opacity ≤ 1) touches it —
a pure speed-up that cannot change the result.
"""

from __future__ import annotations

import torch
from torch import Tensor

NEAR_PLANE = 0.01
EPS2D = 0.3
ALPHA_MIN = 1.0 / 255.0
ALPHA_MAX = 0.99
T_MIN = 1e-4
FOV_MARGIN = 0.3  # the Jacobian's x/z is clamped to the image's tangent range + 30% of it


def quat_to_rotmat(quats: Tensor) -> Tensor:
    """[N, 4] quaternions (w, x, y, z), any length → [N, 3, 3] rotation matrices."""
    w, x, y, z = torch.nn.functional.normalize(quats, dim=-1).unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], -1).reshape(-1, 3, 3)


def jacobian_limits(K: Tensor, width: int, height: int) -> tuple[Tensor, ...]:
    """Clamp range of x/z and y/z for the Jacobian: (x_lo, x_hi, y_lo, y_hi).

    The image spans [-0.5, W - 0.5] in our pixel convention; beyond it by 30% of the
    half field of view the Jacobian is frozen, which keeps far off-screen Gaussians from
    growing huge footprints (3DGS / gsplat behaviour).
    """
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5
    mx, my = FOV_MARGIN * 0.5 * width / fx, FOV_MARGIN * 0.5 * height / fy
    return -cx / fx - mx, (width - cx) / fx + mx, -cy / fy - my, (height - cy) / fy + my


def project(means: Tensor, quats: Tensor, scales: Tensor, viewmat: Tensor, K: Tensor,
            width: int, height: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """EWA projection of N Gaussians into one camera.

    Returns means2d [N, 2] (pixels), conics [N, 3] (Σ₂⁻¹ as a, b, c with
    σ = ½(a dx² + c dy²) + b dx dy), depths [N], valid [N] bool (z ≥ near plane) and
    radius [N]: 3.33σ along the major axis, beyond which α < 1/255 for any opacity ≤ 1.
    """
    W, t = viewmat[:3, :3], viewmat[:3, 3]
    p = means @ W.T + t
    x, y, z = p.unbind(-1)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    x_lo, x_hi, y_lo, y_hi = jacobian_limits(K, width, height)
    tx = z * torch.clamp(x / z, x_lo, x_hi)
    ty = z * torch.clamp(y / z, y_lo, y_hi)
    zero = torch.zeros_like(z)
    J = torch.stack([fx / z, zero, -fx * tx / z**2, zero, fy / z, -fy * ty / z**2], -1)
    T = J.reshape(-1, 2, 3) @ W
    M = quat_to_rotmat(quats) * scales[:, None, :]
    cov2d = T @ M @ M.transpose(1, 2) @ T.transpose(1, 2)
    A, B, C = cov2d[:, 0, 0] + EPS2D, cov2d[:, 0, 1], cov2d[:, 1, 1] + EPS2D
    det = A * C - B * B
    conics = torch.stack([C / det, -B / det, A / det], -1)
    means2d = torch.stack([fx * x / z + cx, fy * y / z + cy], -1)
    radius = 3.33 * torch.sqrt(0.5 * (A + C) + torch.sqrt(0.25 * (A - C) ** 2 + B * B))
    in_front = (z >= NEAR_PLANE) & (det > 0)
    return means2d, conics, z, in_front & torch.isfinite(radius), radius


def _composite_block(pix: Tensor, means2d, conics, opac, feats) -> tuple[Tensor, Tensor]:
    """pix [P, 2] against M depth-sorted Gaussians → features [P, D], alpha [P]."""
    d = pix[:, None, :] - means2d[None]
    dx, dy = d[..., 0], d[..., 1]
    sigma = 0.5 * (conics[:, 0] * dx * dx + conics[:, 2] * dy * dy) + conics[:, 1] * dx * dy
    alpha = torch.clamp(opac * torch.exp(-sigma), max=ALPHA_MAX)
    alpha = torch.where(alpha >= ALPHA_MIN, alpha, torch.zeros_like(alpha))
    T_after = torch.cumprod(1 - alpha, dim=1)
    T_before = torch.cat([torch.ones_like(T_after[:, :1]), T_after[:, :-1]], 1)
    weights = alpha * T_before * (T_after >= T_MIN)
    return weights @ feats, weights.sum(1)


def render_reference(means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor,
                     colors: Tensor, viewmats: Tensor, Ks: Tensor, width: int, height: int,
                     block: int = 16) -> tuple[Tensor, Tensor, Tensor]:
    """Render B cameras. colors: [B, N, C] per-camera colours.

    Returns rgb [B, H, W, C], depth [B, H, W, 1] (Σ wᵢ zᵢ), alpha [B, H, W, 1].
    """
    rows, cols = torch.meshgrid(torch.arange(height), torch.arange(width), indexing="ij")
    pixels = torch.stack([cols, rows], -1).to(means)
    outputs = []
    for b in range(viewmats.shape[0]):
        means2d, conics, depths, valid, radius = project(
            means, quats, scales, viewmats[b], Ks[b], width, height)
        order = torch.sort(depths.detach(), stable=True).indices
        order = order[valid[order]]
        feats = torch.cat([colors[b], depths[:, None]], 1)
        image = means.new_zeros(height, width, feats.shape[1] + 1)
        m2, rad = means2d[order].detach(), radius[order].detach() + 1
        for r0 in range(0, height, block):
            for c0 in range(0, width, block):
                r1, c1 = min(r0 + block, height), min(c0 + block, width)
                near = ((m2[:, 0] + rad >= c0) & (m2[:, 0] - rad <= c1 - 1)
                        & (m2[:, 1] + rad >= r0) & (m2[:, 1] - rad <= r1 - 1))
                idx = order[near]
                if idx.numel() == 0:
                    continue
                f, a = _composite_block(pixels[r0:r1, c0:c1].reshape(-1, 2), means2d[idx],
                                        conics[idx], opacities[idx], feats[idx])
                image = image.index_put(
                    (torch.arange(r0, r1).repeat_interleave(c1 - c0),
                     torch.arange(c0, c1).repeat(r1 - r0)), torch.cat([f, a[:, None]], 1))
        outputs.append(image)
    out = torch.stack(outputs)
    C = colors.shape[-1]
    return out[..., :C], out[..., C:C + 1], out[..., C + 1:]
