"""Sampling texture videos of any length: sliding windows blended at every denoising step.

A sequence longer than one window is covered by windows of `window` latent frames that
overlap by `overlap`. At *every* Euler step each window predicts the velocity of its
frames and the predictions are averaged with linear ramps over the overlaps (weights
k/(overlap+1) rising in one window while falling in the other, summing to 1), so
neighbouring windows are pulled to agree while the whole sequence is denoised together
(one noise draw for the whole sequence). A sequence that fits one window takes exactly the
single-window path. Window sizes are given in *frames* and converted to latent frames
(Wan: 49 frames → 13 latents; an overlap of 5 frames → 2 latents, rounded up).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from avatardyn_models.dtg.backbones import Backbone
from avatardyn_models.dtg.flow import euler_sample, frame_noise

WindowVelocity = Callable[[torch.Tensor, torch.Tensor, slice], torch.Tensor]


def window_starts(length: int, window: int, overlap: int) -> list[int]:
    """Start indices of windows covering `length` frames (the last one flush with the end)."""
    if window < 1 or not 0 <= overlap < window:
        raise ValueError(f"need window ≥ 1 and 0 ≤ overlap < window, got {window}, {overlap}")
    if length <= window:
        return [0]
    stride = window - overlap
    starts = list(range(0, length - window, stride))
    return starts + [length - window]


def window_weights(length: int, window: int, overlap: int) -> tuple[list[int], torch.Tensor]:
    """(starts, [n, min(window, length)] blending weights): 1 inside, linear ramps of
    `overlap` frames on every side that meets another window."""
    starts = window_starts(length, window, overlap)
    size = min(window, length)
    weights = torch.ones(len(starts), size)
    ramp = torch.arange(1, overlap + 1, dtype=torch.float32) / (overlap + 1)
    for k in range(len(starts)):
        if overlap and k > 0:
            weights[k, :overlap] = ramp
        if overlap and k < len(starts) - 1:
            weights[k, size - overlap:] = ramp.flip(0)
    return starts, weights


def blended_velocity(velocity: WindowVelocity, x: torch.Tensor, sigma: torch.Tensor,
                     window: int, overlap: int) -> torch.Tensor:
    """Velocity of a whole sequence x [B,T,...] from per-window predictions, ramp-blended."""
    T = x.shape[1]
    starts, weights = window_weights(T, window, overlap)
    if len(starts) == 1:
        return velocity(x, sigma, slice(0, T))
    total = torch.zeros_like(x)
    norm = torch.zeros(T, dtype=x.dtype, device=x.device)
    shape = (1, -1) + (1,) * (x.dim() - 2)
    for s, w in zip(starts, weights.to(x.device, x.dtype)):
        part = slice(s, s + len(w))
        total[:, part] += w.reshape(shape) * velocity(x[:, part], sigma, part)
        norm[part] += w
    return total / norm.reshape(shape)


def latent_window(backbone: Backbone, window: int, overlap: int) -> tuple[int, int]:
    """Frame window/overlap → latent window/overlap of a backbone (see module docstring)."""
    backbone.check_frames(window)
    lat_overlap = -(-overlap // backbone.frame_step) if overlap > 0 else 0
    lat_window = backbone.latent_frames(window)
    return lat_window, min(lat_overlap, lat_window - 1)


@torch.no_grad()
def sample_latents(backbone: Backbone, cond: torch.Tensor, *, latent_shape: tuple[int, ...],
                   steps: int = 30, shift: float = 1.0, window: int = 49, overlap: int = 5,
                   shared_noise: float = 0.0, regression: bool = False,
                   generator: torch.Generator | None = None) -> torch.Tensor:
    """Denoise latents of `latent_shape` [B,T',C,h,w] given condition latents [B,T',Cc,h,w].

    regression: the baseline trained without noise — zero input, one step."""
    lat_window, lat_overlap = latent_window(backbone, window, overlap)

    def velocity(x, sigma, part):
        return backbone.velocity(x, sigma, cond[:, part])

    if regression:
        noise, steps = torch.zeros(latent_shape, device=cond.device, dtype=cond.dtype), 1
    else:
        noise = frame_noise(latent_shape, shared=shared_noise, generator=generator).to(cond.device, cond.dtype)
    return euler_sample(lambda x, s: blended_velocity(velocity, x, s, lat_window, lat_overlap),
                        noise, steps, shift)


@torch.no_grad()
def generate(backbone: Backbone, identity: torch.Tensor, identity_normal: torch.Tensor,
             normals: torch.Tensor, *, steps: int = 30, shift: float = 1.0, window: int = 49,
             overlap: int = 5, shared_noise: float = 0.0, regression: bool = False,
             seed: int = 0, root_rotation: torch.Tensor | None = None) -> torch.Tensor:
    """A texture video [B,T,3,R,R] for identity [B,3,R,R] (+ its normal map), posed
    root-normalized normal maps [B,T,3,R,R] and the root rotations [B,T,3,3] (None: the
    identity's facing; see `Backbone.condition`); T must suit the backbone (Wan: 4k+1)."""
    backbone.check_frames(normals.shape[1])
    cond = backbone.condition(identity, identity_normal, normals, root_rotation)
    probe = backbone.encode(identity[:, None].expand(-1, normals.shape[1], -1, -1, -1), identity)
    generator = torch.Generator().manual_seed(seed)
    window = min(window, _fit(backbone, normals.shape[1]))
    latents = sample_latents(backbone, cond, latent_shape=tuple(probe.shape), steps=steps, shift=shift,
                             window=window, overlap=min(overlap, window - 1),
                             shared_noise=shared_noise, regression=regression, generator=generator)
    return backbone.decode(latents, identity)


def _fit(backbone: Backbone, frames: int) -> int:
    """The largest valid window ≤ frames (so a short sequence is one window)."""
    return frames - (frames - backbone.frame_offset) % backbone.frame_step


def sample_from_motion(run, identity_path, motion, out, *, steps: int = 30, shift: float | None = None,
                       window: int = 49, overlap: int = 5, lora_scale: float | None = None, seed: int = 0,
                       frames: int = 60, body=None) -> list:
    """`dyna sample-dtg`: a run + identity EXR + motion → `out/%06d.exr` (color, normal),
    index.json, valid.png, identity.exr and preview.mp4. Returns the written frame paths.

    motion: a motion .npz or `dyna synth` motion names (`frames` long); lora_scale: Wan only."""
    from pathlib import Path

    from avatardyn_models.dtg.conditioning import (
        load_motion,
        motion_normal_maps,
        motion_root_rotations,
    )
    from avatardyn_models.dtg.train import load_run
    from avatardyn_models.dtg.video import to_uint8, write_mp4
    from dynahuman_tools.body import load_body_model
    from dynahuman_tools.body.texel_map import TexelMap
    from dynahuman_tools.texture.exr import read_exr
    from dynahuman_tools.texture.video import write_generated_textures

    out = Path(out)
    backbone, config = load_run(run)
    if lora_scale is not None and hasattr(backbone, "lora_scale"):
        backbone.lora_scale = float(lora_scale)
    body = body or load_body_model("anny")
    layers = read_exr(identity_path, ("color", "normal"))
    R = layers["color"].shape[0]
    identity = torch.from_numpy(layers["color"].transpose(2, 0, 1).copy())[None]
    identity_normal = torch.from_numpy(layers["normal"].transpose(2, 0, 1).copy())[None]
    motion = load_motion(motion, body, frames=frames)
    normals = motion_normal_maps(body, motion, R)
    T = len(normals) - (len(normals) - backbone.frame_offset) % backbone.frame_step
    normals, rotation = normals[:T], motion_root_rotations(body, motion)[:T]
    video = generate(backbone, identity, identity_normal, normals[None], root_rotation=rotation[None], steps=steps,
                     shift=config.sample_shift if shift is None else shift, window=window, overlap=overlap,
                     shared_noise=config.shared_noise, regression=config.objective == "regression", seed=seed)[0]
    tmap = TexelMap.for_body(body, R)
    video = video * torch.from_numpy(tmap.valid)
    ids = [int(f) for f in motion.frames[:T]]
    identity = torch.cat([identity[0], identity_normal[0]])
    paths = write_generated_textures(out, body, ids, video, normals, identity, tmap.valid,
                                     f"copied from {identity_path}; frames generated by the DTG run {run}")
    write_mp4(out / "preview.mp4", to_uint8(video, 256), motion.fps)
    return paths
