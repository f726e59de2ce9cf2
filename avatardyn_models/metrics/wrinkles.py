"""Spatial-frequency metrics of generated texture residuals: wrinkle energy and sharpness
(no downloaded weights needed).

Inputs as in `dynamics`: texture videos X [T,3,R,R] (sRGB), the identity texture I [3,R,R]
and a region label map L [R,R] (0 = ignored, k > 0 = region k, e.g. `garment_regions`).
Everything is measured on the residual D_t = X_t − I, so a static identity texture has no
wrinkles (scores exactly 0) whatever detail the identity itself has.

Filtering stays inside the labelled texels: a normalised convolution G∗(D·M) / G∗M with
M = [L > 0] (zero outside the texture), so texels outside the garment (other charts, empty
atlas space) do not leak into the bands, and the texture's border needs no padding rule.

- Fold band: wavelengths λ_min … λ_max in texels; the caller converts from metres, e.g.
  3–8 cm folds at a texel size of s metres → (0.03 / s, 0.08 / s). The band-pass is the
  difference of Gaussians G_σlo − G_σhi with σ = c·λ, c = √(ln 2 / 2) / π ≈ 0.187: a
  Gaussian's amplitude response exp(−2π²σ²f²) is ½ at f = 1/λ, so G_σlo keeps what is
  longer than λ_min, G_σhi what is longer than λ_max, and their difference the folds.
  Wavelengths under 2 texels (Nyquist) are not in the texture: `DEFAULT_FOLD_BAND` = 2–8
  texels is the finest band any resolution holds.
- Wrinkle energy: the mean over frames and texels of the squared band-passed residual
  (summed over channels), per region and over all labelled texels; `wrinkle_report` gives
  each as a ratio to the reference's (regions where the reference has none: NaN).
- Sharpness: the same mean square of the residual's part above the cutoff frequency 1/λ_c,
  D − G_σc∗D with σc = c·λ_c (λ_c defaults to λ_min: detail finer than the finest fold), as
  a ratio to the reference's. A blurred prediction scores < 1 on both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

HALF_RESPONSE = math.sqrt(math.log(2) / 2) / math.pi
DEFAULT_FOLD_BAND = (2.0, 8.0)


@dataclass(frozen=True)
class BandEnergy:
    """Mean squared band-passed residual over all labelled texels and per region 1…K."""

    overall: float
    regions: list[float]


def band_sigmas(band: tuple[float, float]) -> tuple[float, float]:
    """Fold wavelengths (λ_min, λ_max) in texels → the DoG's (σ_lo, σ_hi) in texels."""
    lo, hi = band
    if not 0 < lo < hi:
        raise ValueError(f"a fold band needs 0 < λ_min < λ_max texels, got {band}")
    return HALF_RESPONSE * lo, HALF_RESPONSE * hi


def _gaussian(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """[B, 1, R, R] separable Gaussian blur (radius ⌈3σ⌉), zero outside."""
    r = max(1, math.ceil(3 * sigma))
    t = torch.arange(-r, r + 1, dtype=x.dtype)
    k = torch.exp(-0.5 * (t / sigma) ** 2)
    k = k / k.sum()
    x = F.conv2d(x, k.view(1, 1, 1, -1), padding=(0, r))
    return F.conv2d(x, k.view(1, 1, -1, 1), padding=(r, 0))


def masked_blur(x: torch.Tensor, mask: torch.Tensor, sigma: float) -> torch.Tensor:
    """[T, C, R, R] Gaussian blur of the texels where mask [R, R] is true (normalised
    convolution), zero elsewhere."""
    T, C, R, S = x.shape
    m = mask.to(x.dtype)
    num = _gaussian((x * m).reshape(T * C, 1, R, S), sigma).reshape(T, C, R, S)
    den = _gaussian(m[None, None], sigma)[0, 0]
    return torch.where(mask, num / den.clamp_min(1e-12), 0.0)


def _residual(video: torch.Tensor, identity: torch.Tensor) -> torch.Tensor:
    return video.double() - identity.double()[None]


def _energies(part: torch.Tensor, regions: torch.Tensor) -> BandEnergy:
    """Mean over frames and texels of |part|² summed over channels, overall and per region."""
    e2 = part.square().sum(1).mean(0)  # [R, R]
    K = int(regions.max())
    per = [float(e2[regions == k].mean()) if (regions == k).any() else float("nan")
           for k in range(1, K + 1)]
    return BandEnergy(float(e2[regions > 0].mean()), per)


def wrinkle_energy(video: torch.Tensor, identity: torch.Tensor, regions: torch.Tensor,
                   band: tuple[float, float] = DEFAULT_FOLD_BAND) -> BandEnergy:
    """Fold-band energy of the residual (module docstring)."""
    mask = regions > 0
    lo, hi = band_sigmas(band)
    d = _residual(video, identity)
    return _energies(masked_blur(d, mask, lo) - masked_blur(d, mask, hi), regions)


def high_frequency_energy(video: torch.Tensor, identity: torch.Tensor, regions: torch.Tensor,
                          cutoff: float) -> float:
    """Energy of the residual at wavelengths under `cutoff` texels (module docstring)."""
    if cutoff <= 0:
        raise ValueError(f"the sharpness cutoff must be a positive wavelength in texels, got {cutoff}")
    mask = regions > 0
    d = torch.where(mask, _residual(video, identity), 0.0)
    return _energies(d - masked_blur(d, mask, HALF_RESPONSE * cutoff), regions).overall


def _ratio(a: float, b: float, eps: float = 1e-12) -> float:
    return a / b if b > eps else float("nan")


def wrinkle_report(video: torch.Tensor, reference: torch.Tensor, identity: torch.Tensor,
                   regions: torch.Tensor, band: tuple[float, float] = DEFAULT_FOLD_BAND,
                   cutoff: float | None = None) -> dict[str, float | list[float]]:
    """Wrinkle energy (overall and per region) and sharpness of a video and its reference,
    with the video/reference ratios."""
    w, w_ref = wrinkle_energy(video, identity, regions, band), wrinkle_energy(reference, identity, regions, band)
    cutoff = band[0] if cutoff is None else cutoff
    s = high_frequency_energy(video, identity, regions, cutoff)
    s_ref = high_frequency_energy(reference, identity, regions, cutoff)
    return {"wrinkle_energy": w.overall, "wrinkle_energy_gt": w_ref.overall,
            "wrinkle_energy_ratio": _ratio(w.overall, w_ref.overall),
            "wrinkle_energy_ratio_regions": [_ratio(a, b) for a, b in zip(w.regions, w_ref.regions)],
            "sharpness": s, "sharpness_gt": s_ref, "sharpness_ratio": _ratio(s, s_ref)}
