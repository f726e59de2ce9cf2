"""Full-reference image metrics: PSNR and SSIM (LPIPS lives in `lpips.py`).

Images are float tensors [B, C, H, W] with values in [0, `data_range`] (sRGB as stored,
the convention of the papers these numbers are compared with).

SSIM follows Wang et al. 2004: an 11-tap Gaussian window with σ = 1.5, constants
C1 = (0.01 L)², C2 = (0.03 L)², computed per channel on the pixels where the whole window
fits (no padding) and averaged over pixels and channels — the same numbers as
`skimage.metrics.structural_similarity(gaussian_weights=True, sigma=1.5,
use_sample_covariance=False)`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

SSIM_WINDOW = 11
SSIM_SIGMA = 1.5
SSIM_K1, SSIM_K2 = 0.01, 0.03


def mse(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """[B, C, H, W] × 2 → [B] mean squared error per image (float64)."""
    return (a.double() - b.double()).square().flatten(1).mean(1)


def psnr(a: torch.Tensor, b: torch.Tensor, data_range: float = 1.0) -> torch.Tensor:
    """[B, C, H, W] × 2 → [B] peak signal-to-noise ratio in dB (inf for identical images)."""
    return 10.0 * torch.log10(data_range**2 / mse(a, b))


def gaussian_window(size: int = SSIM_WINDOW, sigma: float = SSIM_SIGMA) -> torch.Tensor:
    """[size] normalised 1D Gaussian taps centred on the middle tap (float64)."""
    x = torch.arange(size, dtype=torch.float64) - (size - 1) / 2
    w = torch.exp(-0.5 * (x / sigma) ** 2)
    return w / w.sum()


def _blur(x: torch.Tensor, taps: torch.Tensor) -> torch.Tensor:
    """Separable 'valid' Gaussian filter of [N, 1, H, W]."""
    x = F.conv2d(x, taps.view(1, 1, 1, -1))
    return F.conv2d(x, taps.view(1, 1, -1, 1))


def ssim_map(a: torch.Tensor, b: torch.Tensor, data_range: float = 1.0) -> torch.Tensor:
    """[B, C, H, W] × 2 → [B, C, H-10, W-10] local SSIM (module docstring), float64."""
    if min(a.shape[-2:]) < SSIM_WINDOW:
        raise ValueError(
            f"SSIM needs images of at least {SSIM_WINDOW}² pixels, got {tuple(a.shape[-2:])}"
        )
    B, C, H, W = a.shape
    taps = gaussian_window().to(a.device)
    x = a.double().reshape(B * C, 1, H, W)
    y = b.double().reshape(B * C, 1, H, W)
    mu_x, mu_y = _blur(x, taps), _blur(y, taps)
    var_x = _blur(x * x, taps) - mu_x**2
    var_y = _blur(y * y, taps) - mu_y**2
    cov = _blur(x * y, taps) - mu_x * mu_y
    c1, c2 = (SSIM_K1 * data_range) ** 2, (SSIM_K2 * data_range) ** 2
    s = ((2 * mu_x * mu_y + c1) * (2 * cov + c2)) / (
        (mu_x**2 + mu_y**2 + c1) * (var_x + var_y + c2)
    )
    return s.reshape(B, C, *s.shape[-2:])


def ssim(a: torch.Tensor, b: torch.Tensor, data_range: float = 1.0) -> torch.Tensor:
    """[B, C, H, W] × 2 → [B] mean SSIM per image (1 for identical images)."""
    return ssim_map(a, b, data_range).flatten(1).mean(1)
