"""Rectified flow: the DTG's training objective and its Euler sampler.

    x_t = (1 − σ) x0 + σ ε,        velocity v = dx_t/dσ = ε − x0

σ = 0 is data and σ = 1 is noise. The network predicts v; sampling integrates
dx/dσ = v from σ = 1 down to 0 with Euler steps on a *shifted* schedule

    shift(σ) = s σ / (1 + (s − 1) σ)

(s > 1 spends more steps at high noise, as SD3 and Wan do). Training draws σ from a
logit-normal (σ = sigmoid(N(μ, s²)), most weight at mid noise) or uniformly, then shifts.

Noise may be *partly shared across frames*: ε_t = √ρ ε_shared + √(1−ρ) ε_t,own keeps
unit variance per element while correlating the frames' noise, so neighbouring frames
start from related noise and agree more easily on a fold's phase.

The regression baseline is the same machinery with zero noise: x_t = 0 at σ = 1, the
target −x0, and one Euler step returns the prediction.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

VelocityFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def shift_sigma(sigma: torch.Tensor, shift: float) -> torch.Tensor:
    """s σ / (1 + (s − 1) σ): the time shift of a flow schedule (identity for s = 1)."""
    return shift * sigma / (1.0 + (shift - 1.0) * sigma)


def sample_sigmas(
    batch: int,
    *,
    mode: str = "logit_normal",
    mean: float = 0.0,
    std: float = 1.0,
    shift: float = 1.0,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """[batch] training noise levels in (0, 1): "logit_normal" or "uniform", then shifted."""
    if mode == "logit_normal":
        sigma = torch.sigmoid(mean + std * torch.randn(batch, generator=generator, device=device))
    elif mode == "uniform":
        sigma = torch.rand(batch, generator=generator, device=device)
    else:
        raise ValueError(f"sigma sampling mode '{mode}' is not 'logit_normal' or 'uniform'")
    return shift_sigma(sigma, shift)


def frame_noise(
    shape: tuple[int, ...],
    *,
    shared: float = 0.0,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Unit-variance noise [B, T, ...] whose frames share a fraction `shared` ∈ [0, 1] of
    their variance (ρ of the module docstring)."""
    if not 0.0 <= shared <= 1.0:
        raise ValueError(f"shared noise fraction {shared} is not in [0, 1]")
    own = torch.randn(shape, generator=generator, device=device, dtype=dtype)
    if shared == 0.0:
        return own
    common = torch.randn((shape[0], 1, *shape[2:]), generator=generator, device=device, dtype=dtype)
    return shared**0.5 * common + (1.0 - shared) ** 0.5 * own


def noisy_sample(x0: torch.Tensor, noise: torch.Tensor, sigma: torch.Tensor) -> torch.Tensor:
    """x_t = (1 − σ) x0 + σ ε, with σ [B] broadcast over the other dimensions."""
    s = sigma.reshape(-1, *([1] * (x0.dim() - 1))).to(x0.dtype)
    return (1.0 - s) * x0 + s * noise


def velocity_target(x0: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """The rectified-flow velocity ε − x0."""
    return noise - x0


def flow_loss(
    velocity: torch.Tensor, x0: torch.Tensor, noise: torch.Tensor, weight: torch.Tensor | None = None,
    sample_weight: torch.Tensor | None = None,
) -> torch.Tensor:
    """Mean squared velocity error; `weight` (broadcastable to x0, e.g. the valid texels)
    makes it a weighted mean; `sample_weight` [B] scales each sample's error (a loss
    weighting over σ, not renormalised)."""
    err = (velocity.float() - velocity_target(x0, noise).float()) ** 2
    if sample_weight is not None:
        err = err * sample_weight.float().reshape(-1, *([1] * (err.dim() - 1)))
    if weight is None:
        return err.mean()
    w = weight.to(err.dtype).expand_as(err)
    return (err * w).sum() / w.sum().clamp_min(1e-8)


def sigma_schedule(steps: int, shift: float = 1.0) -> torch.Tensor:
    """[steps + 1] noise levels from 1 down to 0, shifted."""
    if steps < 1:
        raise ValueError(f"the sampler needs at least one step, got {steps}")
    return shift_sigma(torch.linspace(1.0, 0.0, steps + 1), shift)


def euler_sample(velocity_fn: VelocityFn, noise: torch.Tensor, steps: int, shift: float = 1.0) -> torch.Tensor:
    """Integrate dx/dσ = velocity_fn(x, σ[B]) from x = noise at σ = 1 to σ = 0."""
    sigmas = sigma_schedule(steps, shift).to(noise.device)
    x = noise
    for s, s_next in zip(sigmas[:-1], sigmas[1:]):
        v = velocity_fn(x, s.expand(x.shape[0]))
        x = x + (s_next - s).to(x.dtype) * v.to(x.dtype)
    return x
