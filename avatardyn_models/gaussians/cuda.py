"""The CUDA backend: gsplat's `rasterization`, imported only when tensors are on a GPU."""

from __future__ import annotations

from torch import Tensor

from dynahuman_tools.errors import DynaError

from .reference import EPS2D, NEAR_PLANE


def gsplat_intrinsics(Ks: Tensor) -> Tensor:
    """[B, 3, 3] our intrinsics (first pixel's centre at (0, 0)) → gsplat's, whose pixel
    centres sit at (col + 0.5, row + 0.5): the principal point moves by half a pixel."""
    corner = Ks.clone()
    corner[..., :2, 2] += 0.5
    return corner


def render_cuda(means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor, colors: Tensor,
                viewmats: Tensor, Ks: Tensor, width: int, height: int
                ) -> tuple[Tensor, Tensor, Tensor]:
    """Render B cameras with gsplat. colors: [B, N, C] per-camera colours.

    Returns rgb [B, H, W, C], depth [B, H, W, 1] (Σ wᵢ zᵢ), alpha [B, H, W, 1].
    Cameras go through `gsplat_intrinsics`. gsplat clamps α at 0.999 where the others
    clamp at 0.99, so the backends differ where a Gaussian is nearly opaque.
    """
    try:
        from gsplat import rasterization
    except ImportError as err:
        raise DynaError(
            f"the cuda Gaussian renderer needs gsplat ({err})",
            fix="pip install 'avatardynamizer[cuda]' (gsplat, packaging), or pass backend='cpu'",
        ) from err
    out, alpha, _ = rasterization(
        means, quats, scales, opacities, colors, viewmats, gsplat_intrinsics(Ks), width, height,
        near_plane=NEAR_PLANE, eps2d=EPS2D, tile_size=16, render_mode="RGB+D",
        rasterize_mode="classic", packed=False,
    )
    C = colors.shape[-1]
    return out[..., :C], out[..., C:C + 1], alpha
