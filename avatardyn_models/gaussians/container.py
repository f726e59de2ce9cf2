"""The `Gaussians` container: one set of 3D Gaussians, activated parameters, torch tensors."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch
from torch import Tensor

SH_C0 = 0.28209479177387814  # the degree-0 real spherical harmonic, 1 / (2 sqrt(pi))


@dataclass
class Gaussians:
    """N 3D Gaussians with *activated* parameters (what the renderer consumes).

    Attributes:
        means: [N, 3] centres, world frame, meters.
        quats: [N, 4] rotations as quaternions (w, x, y, z); need not be unit length —
            the renderer normalizes them, so they can be optimized unconstrained.
        scales: [N, 3] standard deviations along the rotated axes, meters (> 0). Optimize
            log-scales and pass `log_scales.exp()`, as 3DGS does.
        opacities: [N] in (0, 1]; optimize logits and pass `logits.sigmoid()`.
        colors: [N, 3] RGB (linear in whatever space the images use), or [N, K, 3]
            spherical-harmonic coefficients with K = (degree + 1)² ∈ {1, 4, 9, 16},
            evaluated per camera as `0.5 + Σ sh_k Y_k(dir)` (the 3DGS convention).
    """

    means: Tensor
    quats: Tensor
    scales: Tensor
    opacities: Tensor
    colors: Tensor

    def __post_init__(self):
        n = self.means.shape[0]
        expected = {"means": (n, 3), "quats": (n, 4), "scales": (n, 3), "opacities": (n,)}
        for name, shape in expected.items():
            if tuple(getattr(self, name).shape) != shape:
                raise ValueError(
                    f"Gaussians.{name} has shape {tuple(getattr(self, name).shape)}, "
                    f"expected {shape} for {n} Gaussians"
                )
        ok_rgb = self.colors.shape == (n, 3)
        ok_sh = self.colors.ndim == 3 and self.colors.shape[0] == n and self.colors.shape[2] == 3
        if not (ok_rgb or (ok_sh and math.isqrt(self.colors.shape[1]) ** 2 == self.colors.shape[1])):
            raise ValueError(
                f"Gaussians.colors has shape {tuple(self.colors.shape)}, expected [{n}, 3] RGB "
                f"or [{n}, K, 3] SH coefficients with K in (1, 4, 9, 16)"
            )

    def __len__(self) -> int:
        return int(self.means.shape[0])

    @property
    def sh_degree(self) -> int | None:
        """Spherical-harmonic degree of `colors`, or None when they are plain RGB."""
        return None if self.colors.ndim == 2 else math.isqrt(self.colors.shape[1]) - 1

    @property
    def device(self) -> torch.device:
        return self.means.device

    @classmethod
    def from_logits(
        cls, means: Tensor, quats: Tensor, log_scales: Tensor, opacity_logits: Tensor, colors: Tensor
    ) -> Gaussians:
        """Gaussians from unconstrained parameters (log-scales, opacity logits), as optimized."""
        return cls(means, quats, log_scales.exp(), opacity_logits.sigmoid(), colors)

    def to(self, *args, **kwargs) -> Gaussians:
        """A copy with every tensor moved/cast like `Tensor.to(*args, **kwargs)`."""
        return Gaussians(**{f.name: getattr(self, f.name).to(*args, **kwargs) for f in fields(self)})

    def detach(self) -> Gaussians:
        return Gaussians(**{f.name: getattr(self, f.name).detach() for f in fields(self)})

    def __getitem__(self, index) -> Gaussians:
        """The Gaussians selected by `index` (a mask, index tensor or slice) along N."""
        return Gaussians(**{f.name: getattr(self, f.name)[index] for f in fields(self)})
