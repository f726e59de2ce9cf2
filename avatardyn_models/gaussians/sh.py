"""Real spherical harmonics up to degree 3 in the 3DGS convention (view-dependent colour)."""

from __future__ import annotations

import torch
from torch import Tensor

from .container import SH_C0

_C1 = 0.4886025119029199
_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792,
       0.5462742152960396)
_C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
       -0.4570457994644658, 1.445305721320277, -0.5900435899266435)


def sh_basis(dirs: Tensor, degree: int) -> Tensor:
    """[..., 3] unit directions → [..., (degree + 1)²] basis values Y_k(dir)."""
    x, y, z = dirs.unbind(-1)
    basis = [torch.full_like(x, SH_C0)]
    if degree >= 1:
        basis += [-_C1 * y, _C1 * z, -_C1 * x]
    if degree >= 2:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        basis += [_C2[0] * xy, _C2[1] * yz, _C2[2] * (2 * zz - xx - yy), _C2[3] * xz,
                  _C2[4] * (xx - yy)]
    if degree >= 3:
        basis += [
            _C3[0] * y * (3 * xx - yy),
            _C3[1] * xy * z,
            _C3[2] * y * (4 * zz - xx - yy),
            _C3[3] * z * (2 * zz - 3 * xx - 3 * yy),
            _C3[4] * x * (4 * zz - xx - yy),
            _C3[5] * z * (xx - yy),
            _C3[6] * x * (xx - 3 * yy),
        ]
    return torch.stack(basis, -1)


def sh_to_rgb(sh: Tensor, means: Tensor, camera_centers: Tensor) -> Tensor:
    """Per-camera colours of SH Gaussians.

    sh: [N, K, 3] coefficients; means: [N, 3]; camera_centers: [B, 3] → [B, N, 3],
    `max(0, 0.5 + Σ_k sh_k Y_k(d))` with d the unit direction camera → Gaussian.
    """
    degree = int(round(sh.shape[1] ** 0.5)) - 1
    dirs = torch.nn.functional.normalize(means[None] - camera_centers[:, None], dim=-1)
    values = torch.einsum("bnk,nkc->bnc", sh_basis(dirs, degree), sh)
    return (values + 0.5).clamp_min(0.0)
