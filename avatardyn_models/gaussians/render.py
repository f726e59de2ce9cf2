"""`render`: the one functional entry point of the differentiable Gaussian renderer."""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
from torch import Tensor

from dynahuman_tools.camera import Camera
from dynahuman_tools.errors import DynaError

from .cameras import CameraBatch
from .container import Gaussians
from .sh import sh_to_rgb

BACKENDS = ("auto", "cpu", "cuda", "reference")


class RenderOutput(NamedTuple):
    """rgb [B, H, W, C] (background composited), alpha [B, H, W, 1] (accumulated opacity),
    depth [B, H, W, 1]: Σ wᵢ zᵢ with zᵢ the camera-frame depth of each centre — divide by
    `alpha` for the expected depth of the covered pixels."""

    rgb: Tensor
    alpha: Tensor
    depth: Tensor


def render(
    gaussians: Gaussians,
    cameras: Sequence[Camera] | CameraBatch,
    width: int,
    height: int,
    background: Tensor | None = None,
    backend: str = "auto",
) -> RenderOutput:
    """Render `gaussians` into B cameras, differentiable w.r.t. all Gaussian parameters.

    cameras: `Camera` objects (their size must be width × height; distortion is
    ignored — render `camera.undistorted()`) or a `CameraBatch` on the Gaussians' device.
    background: [C] or [B, C] colour behind the Gaussians (default black).
    backend: "cpu" (numba, float32), "cuda" (gsplat), "reference" (slow pure torch, the
    definition of correctness) or "auto" = "cuda" on a CUDA device, else "cpu".
    See `reference` for the exact semantics every backend follows.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend={backend!r}: expected one of {', '.join(BACKENDS)}")
    device = gaussians.device
    batch = _camera_batch(cameras, width, height, device, gaussians.means.dtype)
    if batch.viewmats.device != device:
        raise ValueError(
            f"cameras are on {batch.viewmats.device} but the Gaussians on {device}: "
            "move the CameraBatch with .to(device)"
        )
    colors = _per_camera_colors(gaussians, batch)
    fn = _backend_fn(backend, device)
    rgb, depth, alpha = fn(gaussians.means, gaussians.quats, gaussians.scales,
                           gaussians.opacities, colors, batch.viewmats, batch.Ks, width, height)
    if background is not None:
        bg = background.to(rgb).reshape(-1, 1, 1, rgb.shape[-1])
        rgb = rgb + (1.0 - alpha) * bg
    return RenderOutput(rgb, alpha, depth)


def _camera_batch(cameras, width: int, height: int, device, dtype) -> CameraBatch:
    if isinstance(cameras, CameraBatch):
        return cameras
    for cam in cameras:
        if (cam.width, cam.height) != (width, height):
            raise ValueError(
                f"camera '{cam.name}' is {cam.width}×{cam.height} but the render is "
                f"{width}×{height}: pass camera.resized({width}, {height})"
            )
    return CameraBatch.from_cameras(cameras, device=device, dtype=dtype)


def _per_camera_colors(gaussians: Gaussians, batch: CameraBatch) -> Tensor:
    """[B, N, C] colours: RGB broadcast to every camera, or SH evaluated per view."""
    if gaussians.sh_degree is None:
        return gaussians.colors[None].expand(len(batch), -1, -1)
    return sh_to_rgb(gaussians.colors, gaussians.means, batch.centers().to(gaussians.means))


def _backend_fn(backend: str, device: torch.device):
    if backend == "auto":
        backend = "cuda" if device.type == "cuda" else "cpu"
    if backend == "cuda":
        if device.type != "cuda":
            raise DynaError(f"backend='cuda' with tensors on {device}",
                            fix="move the Gaussians to a CUDA device or use backend='cpu'")
        from .cuda import render_cuda

        return render_cuda
    if backend == "cpu":
        if device.type != "cpu":
            raise DynaError(f"backend='cpu' with tensors on {device}",
                            fix="use backend='auto' (gsplat on CUDA) or move them with .cpu()")
        from .cpu import render_cpu

        return render_cpu
    from .reference import render_reference

    return render_reference
