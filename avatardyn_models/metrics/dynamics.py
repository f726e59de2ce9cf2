"""Metrics of generated texture *dynamics* (no downloaded weights needed).

All take texture videos X [T,3,R,R] (sRGB), the identity texture I [3,R,R] and a region
label map L [R,R] (long; 0 = ignored, k > 0 = region k, e.g. garment ∩ body part). The
residual is D_t = X_t − I.

- dynamics energy: mean over labelled texels of the temporal standard deviation of D
  (per texel and channel) — how much the texture moves relative to its own mean over time.
- flicker: mean over t of the mean |X_{t+1} − X_t| over labelled texels — frame-to-frame
  change; jitter raises it much more than smooth, pose-following dynamics do.
- region energy series: E_k(t) = mean over texels of region k of |D_t|² — how strongly
  each region deviates from the identity in each frame; `region_correlation` is the mean
  Pearson correlation over time of E_k between a video and its reference (regions whose
  reference series is constant are skipped), i.e. whether dynamics follow the pose.
  `garment_regions` builds the label map: garment texels split by body part, regions
  under `min_texels` dropped — at a 32² working resolution a body-part map has parts of
  1–8 texels (pelvis, neck), whose per-frame mean is one or two texels' aliasing, not a
  region's energy. Sanity reference: the GT against itself delayed by one frame scores
  0.98 on the `dyna synth` held-out jog (bench_dtg's `gt_delayed_1` row).
- KID over texture-patch statistics: the unbiased squared MMD with the cubic polynomial
  kernel k(x,y) = (xᵀy/d + 1)³ (as in KID) between sets of raw spatio-temporal residual
  patches (2 frames × p×p texels × 3 channels, fully inside the labelled area), so
  distributions of local appearance *and* its change are compared.
- wrinkle energy and sharpness (`wrinkles`): fold-band and high-frequency energy of the
  residual, as ratios to the reference's; `dynamics_report` includes them.
"""

from __future__ import annotations

import torch

from avatardyn_models.metrics.wrinkles import DEFAULT_FOLD_BAND, wrinkle_report


def _residual(video: torch.Tensor, identity: torch.Tensor) -> torch.Tensor:
    return video.float() - identity.float()[None]


def dynamics_energy(video: torch.Tensor, identity: torch.Tensor, regions: torch.Tensor) -> float:
    """Mean temporal std of the residual over labelled texels (module docstring)."""
    mask = regions > 0
    return float(_residual(video, identity).std(0, unbiased=False)[:, mask].mean())


def flicker(video: torch.Tensor, regions: torch.Tensor) -> float:
    """Mean absolute frame-to-frame change over labelled texels."""
    mask = regions > 0
    return float((video[1:].float() - video[:-1].float()).abs()[:, :, mask].mean())


def garment_regions(parts: torch.Tensor, garment: torch.Tensor, min_texels: int = 16) -> torch.Tensor:
    """[R,R] long labels 1…K: the garment texels (garment [R,R] bool) of each body part
    (parts [R,R] long, 0 = none) with at least `min_texels` texels, numbered in part order;
    0 elsewhere."""
    labels = torch.zeros_like(parts)
    inside = torch.where(garment, parts, 0)
    for part in inside.unique().tolist():
        if part > 0 and int((inside == part).sum()) >= min_texels:
            labels[inside == part] = int(labels.max()) + 1
    return labels


def region_energy(video: torch.Tensor, identity: torch.Tensor, regions: torch.Tensor) -> torch.Tensor:
    """[K, T] per-region, per-frame mean squared residual for labels 1…K."""
    d2 = _residual(video, identity).square().sum(1)  # [T,R,R]
    K = int(regions.max())
    return torch.stack([d2[:, regions == k].mean(1) if (regions == k).any() else torch.zeros(len(video))
                        for k in range(1, K + 1)])


def region_correlation(video: torch.Tensor, reference: torch.Tensor, identity: torch.Tensor,
                       regions: torch.Tensor, eps: float = 1e-12) -> float:
    """Mean over regions of the Pearson correlation over time of `region_energy`."""
    a, b = region_energy(video, identity, regions), region_energy(reference, identity, regions)
    a, b = a - a.mean(1, keepdim=True), b - b.mean(1, keepdim=True)
    keep = b.square().mean(1) > eps
    if not keep.any():
        return float("nan")
    corr = (a * b).sum(1) / ((a.square().sum(1) * b.square().sum(1)).sqrt() + eps)
    return float(corr[keep].mean())


def residual_patches(video: torch.Tensor, identity: torch.Tensor, regions: torch.Tensor,
                     patch: int = 8, max_patches: int = 2000, seed: int = 0) -> torch.Tensor:
    """[N, 2·3·p²] spatio-temporal residual patches (pairs of consecutive frames, p×p
    texels fully inside the labelled area), a fixed random subset of at most max_patches."""
    d = _residual(video, identity)
    pairs = torch.cat([d[:-1], d[1:]], 1)  # [T-1, 6, R, R]
    cols = torch.nn.functional.unfold(pairs, patch, stride=patch // 2)  # [T-1, 6p², L]
    inside = torch.nn.functional.unfold((regions > 0).float()[None, None], patch, stride=patch // 2)[0].min(0).values
    feats = cols[:, :, inside > 0.5].permute(0, 2, 1).reshape(-1, cols.shape[1])
    if len(feats) > max_patches:
        feats = feats[torch.randperm(len(feats), generator=torch.Generator().manual_seed(seed))[:max_patches]]
    return feats


def kid(x: torch.Tensor, y: torch.Tensor) -> float:
    """Unbiased MMD² with the kernel (xᵀy/d + 1)³ between feature sets [N,d] and [M,d]."""
    d = x.shape[1]
    x, y = x.double(), y.double()
    kxx, kyy, kxy = ((x @ x.T) / d + 1) ** 3, ((y @ y.T) / d + 1) ** 3, ((x @ y.T) / d + 1) ** 3
    n, m = len(x), len(y)
    sxx = (kxx.sum() - kxx.diagonal().sum()) / (n * (n - 1))
    syy = (kyy.sum() - kyy.diagonal().sum()) / (m * (m - 1))
    return float(sxx + syy - 2 * kxy.mean())


def patch_kid(video: torch.Tensor, reference: torch.Tensor, identity: torch.Tensor, regions: torch.Tensor,
              patch: int = 8, max_patches: int = 2000, scale: float = 10.0) -> float:
    """KID between residual patches of a video and of its reference; residuals are
    multiplied by `scale` first so the cubic kernel sees unit-order values."""
    a = residual_patches(video, identity, regions, patch, max_patches, seed=0) * scale
    b = residual_patches(reference, identity, regions, patch, max_patches, seed=1) * scale
    return kid(a, b)


def dynamics_report(video: torch.Tensor, reference: torch.Tensor, identity: torch.Tensor,
                    regions: torch.Tensor, fold_band: tuple[float, float] = DEFAULT_FOLD_BAND,
                    sharpness_cutoff: float | None = None) -> dict[str, float | list[float]]:
    """All metrics of a generated video against its reference, with the ratios; fold_band
    (wavelengths in texels) and sharpness_cutoff as in `wrinkles.wrinkle_report`."""
    e, e_ref = dynamics_energy(video, identity, regions), dynamics_energy(reference, identity, regions)
    f, f_ref = flicker(video, regions), flicker(reference, regions)
    return {"energy": e, "energy_gt": e_ref, "energy_ratio": e / max(e_ref, 1e-12),
            "flicker": f, "flicker_gt": f_ref, "flicker_ratio": f / max(f_ref, 1e-12),
            "region_correlation": region_correlation(video, reference, identity, regions),
            "kid": patch_kid(video, reference, identity, regions),
            **wrinkle_report(video, reference, identity, regions, fold_band, sharpness_cutoff)}
