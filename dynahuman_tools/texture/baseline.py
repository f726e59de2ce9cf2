"""The comparison baseline of the texture solve: Adam on `torch.nn.functional.grid_sample`.

Same objective as `solve.solve_texture` — Σ w‖I − bilinear(T)‖² + Σ_k (μ·W_k + λ)‖T_k − S_k‖²,
border-clamped bilinear lookups at texel coordinates (``align_corners=True`` puts texel
centres at −1…1) — minimised by first-order steps instead of conjugate gradients on the
normal equations. Used by `bench/bench_texture.py` to report the speed ratio.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
import torch.nn.functional as F

from dynahuman_tools.texture.solve import Samples, normal_equations


def adam_texture(
    samples: Samples,
    resolution: int,
    start: np.ndarray,
    *,
    prior: float = 1.0,
    damping: float = 0.005,
    iterations: int = 100,
    lr: float = 0.02,
    callback: Callable[[int, np.ndarray], bool] | None = None,
) -> np.ndarray:
    """Optimise an [R, R, 3] texture from `start` (the splat S, also the prior's anchor) with
    Adam; μ = `prior`, λ = `damping` as in `solve.solve_texture`.

    callback(iteration, texture) is called after every step; returning True stops early.
    Returns the [R, R, 3] float32 texture.
    """
    R = int(resolution)
    anchor = torch.as_tensor(np.ascontiguousarray(start.transpose(2, 0, 1)), dtype=torch.float32)[None]
    texture = anchor.clone().requires_grad_(True)
    xy = np.stack([samples.x, samples.y], -1) / np.float32(R - 1) * 2 - 1
    grid = torch.as_tensor(xy, dtype=torch.float32)[None, None]
    target = torch.as_tensor(samples.color.T, dtype=torch.float32)[None, :, None]
    weight = torch.as_tensor(samples.weight, dtype=torch.float32)[None, None, None]
    texel_weight = normal_equations(samples, R).weight if prior > 0 else np.zeros((R, R))
    pull = torch.as_tensor(prior * texel_weight + damping, dtype=torch.float32)[None, None]
    scale = 1.0 / max(float(samples.weight.sum()), 1e-12)
    optimizer = torch.optim.Adam([texture], lr=lr)
    for step in range(int(iterations)):
        optimizer.zero_grad(set_to_none=True)
        pred = F.grid_sample(texture, grid, mode="bilinear", padding_mode="border", align_corners=True)
        data = (weight * (pred - target) ** 2).sum()
        loss = scale * (data + (pull * (texture - anchor) ** 2).sum())
        loss.backward()
        optimizer.step()
        if callback is not None and callback(step + 1, _image(texture)):
            break
    return _image(texture)


def _image(texture: torch.Tensor) -> np.ndarray:
    return texture.detach()[0].permute(1, 2, 0).numpy().copy()
