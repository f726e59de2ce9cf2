"""`tiny`: a small spatio-temporal UNet that denoises the residual to the identity texture.

Latents are the colour residual (texture − identity) area-downsampled to `resolution`
and divided by `latent_scale` (about the data's residual std per texel, so the flow sees
unit-scale signal; pixel-unshuffling keeps that scale). `resolution` is meant to be the
GGD's: at 32² a texel spans ~5 cm of body, too coarse for a 3–8 cm fold, so the demo
generates at its decoder's 128² with `patch` 4 (the UNet still runs at 32², near the
step cost: 0.61 s against 0.49 s on 2 shared cores). The pixel-shuffled output needs no
full-resolution smoothing: after 120 demo steps its residual showed no seams at patch
borders (texel steps across them 0.97× those inside, GT 0.99×) and no pattern repeating
with the patch; a zero-initialised full-resolution 3×3 convolution after the shuffle
only smoothed across the borders more than inside (0.85×), for 16 % more step time.
`decode` adds the residual back to the identity at the identity's resolution; going up
it uses the bilinear interpolant whose area averages are the generated residual itself
(`upsample_residual`), so the GGD's area-downsampling of a 256² texture to its 128²
hands it the DTG's own residual, texel for texel, not a blurred one.

The condition per frame is the downsampled identity colour, identity normal map and posed
root-normalized normal map (9 channels), and with `world_normals` the posed normal map
rotated back to the world frame (12 channels): the capture's lights are fixed in the
world, so the residual's shading follows the world normal while the folds follow the
root-frame pose (see `dtg.conditioning`).

With `prediction="sample"` (the default) the UNet predicts the clean latents x̂0 and the
velocity is derived from them, v = (x_t − x̂0)/σ, trained with the velocity loss weighted
by σ² (= the x̂0 error). The zero-initialised output then means x̂0 = 0, i.e. the identity
texture, and the first thing the net learns is the conditional mean (at σ = 1 this *is*
the regression baseline); a velocity-predicting net instead starts at v = 0, which
returns the initial noise — on the 2-core demo budget (~50 steps in 2 minutes) its
samples were still mostly noise (flicker 10× GT's). Sampling is the same Euler
integration of the same flow either way.

The UNet (per-frame 2D convolutions, pixel-unshuffled by `patch`) mixes time in two ways:
zero-initialised temporal convolutions (kernel 3) at full latent resolution, and temporal
self-attention over the whole window at the two coarser levels. The attention is what
lets all frames of a window agree on a fold's phase — short temporal convolutions alone
left the phase jittering from frame to frame in the prototype.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from avatardyn_models.dtg.backbones import Backbone
from avatardyn_models.dtg.conditioning import light_frame_normals

COND_CHANNELS = 9  # identity colour + identity normal + posed root-frame normal
SIGMA_MIN = 1e-4  # floor of σ in v = (x_t − x̂0)/σ; the sampler never asks at σ = 0


def resize_texture(x: torch.Tensor, size: int) -> torch.Tensor:
    """[N,C,R,R] → [N,C,size,size]: area average going down, bilinear going up."""
    if x.shape[-1] == size:
        return x
    if x.shape[-1] > size:
        return F.interpolate(x, size=(size, size), mode="area")
    return F.interpolate(x, size=(size, size), mode="bilinear", align_corners=False)


def _area_of_bilinear(r: int, k: int) -> torch.Tensor:
    """[r,r] M of one axis of "bilinear upsampling by k, then area-averaging by k" (float64):
    column j is what that round trip makes of a unit texel j. Both steps are separable, so
    on an [r,r] image X the round trip is M X Mᵀ."""
    deltas = torch.eye(r, dtype=torch.float64)[:, None, None, :]
    up = F.interpolate(deltas, size=(1, r * k), mode="bilinear", align_corners=False)
    return F.avg_pool2d(up, (1, k))[:, 0, 0].T


def upsample_residual(x: torch.Tensor, size: int) -> torch.Tensor:
    """[N,C,r,r] → [N,C,size,size]: the bilinear interpolant whose area averages back to r
    are x itself, when r divides size (a plain bilinear upsample blurs texel-scale detail:
    area-averaged back, a checkerboard keeps a quarter of its amplitude). x is first
    prefiltered by the round trip's inverse, S = M⁻¹ X M⁻ᵀ (`_area_of_bilinear`; its
    eigenvalues lie in [½, 1], so the inverse is well conditioned). Going down, or to a
    size r does not divide: `resize_texture`."""
    r = x.shape[-1]
    if size <= r or size % r:
        return resize_texture(x, size)
    inverse = torch.linalg.inv(_area_of_bilinear(r, size // r)).to(x)
    return resize_texture(inverse @ x @ inverse.T, size)


def _frames(x: torch.Tensor, size: int) -> torch.Tensor:
    """[B,T,C,R,R] resized per frame."""
    B, T = x.shape[:2]
    return resize_texture(x.flatten(0, 1), size).unflatten(0, (B, T))


def sinusoidal(x: torch.Tensor, dim: int) -> torch.Tensor:
    """[N] → [N, dim] sin/cos features with periods from 1 to 10⁴."""
    half = dim // 2
    freqs = torch.exp(-math.log(1e4) * torch.arange(half, device=x.device, dtype=torch.float32) / half)
    angles = x.float()[:, None] * freqs[None]
    return torch.cat([angles.sin(), angles.cos()], -1)


def _groups(channels: int) -> int:
    return min(8, channels)


class ResBlock(nn.Module):
    """GroupNorm–SiLU–conv ×2 with the noise embedding as scale + shift; zero-init last conv."""

    def __init__(self, cin: int, cout: int, emb_dim: int):
        super().__init__()
        self.norm1 = nn.GroupNorm(_groups(cin), cin)
        self.conv1 = nn.Conv2d(cin, cout, 3, padding=1)
        self.emb = nn.Linear(emb_dim, 2 * cout)
        self.norm2 = nn.GroupNorm(_groups(cout), cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=1)
        nn.init.zeros_(self.conv2.weight)
        nn.init.zeros_(self.conv2.bias)
        self.skip = nn.Conv2d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        h = self.conv1(F.silu(self.norm1(x)))
        scale, shift = self.emb(emb)[:, :, None, None].chunk(2, 1)
        h = self.norm2(h) * (1 + scale) + shift
        return self.skip(x) + self.conv2(F.silu(h))


class TemporalConv(nn.Module):
    """Residual kernel-3 convolution over time at every texel, zero-initialised."""

    def __init__(self, channels: int):
        super().__init__()
        self.norm = nn.GroupNorm(_groups(channels), channels)
        self.conv = nn.Conv1d(channels, channels, 3, padding=1, padding_mode="replicate")
        nn.init.zeros_(self.conv.weight)
        nn.init.zeros_(self.conv.bias)

    def forward(self, x: torch.Tensor, frames: int) -> torch.Tensor:
        BT, C, H, W = x.shape
        h = self.norm(x).unflatten(0, (-1, frames)).permute(0, 3, 4, 2, 1).reshape(-1, C, frames)
        h = self.conv(h).reshape(-1, H, W, C, frames).permute(0, 4, 3, 1, 2).reshape(BT, C, H, W)
        return x + h


class TemporalAttention(nn.Module):
    """Residual multi-head self-attention over the frames of a window at every texel,
    with sinusoidal frame-position features; output projection zero-initialised."""

    def __init__(self, channels: int, heads: int):
        super().__init__()
        self.heads = heads
        self.norm = nn.LayerNorm(channels)
        self.qkv = nn.Linear(channels, 3 * channels)
        self.out = nn.Linear(channels, channels)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, x: torch.Tensor, frames: int) -> torch.Tensor:
        BT, C, H, W = x.shape
        seq = x.unflatten(0, (-1, frames)).permute(0, 3, 4, 1, 2).reshape(-1, frames, C)
        pos = sinusoidal(torch.arange(frames, device=x.device), C).to(x.dtype)
        q, k, v = self.qkv(self.norm(seq) + pos).unflatten(-1, (3, self.heads, -1)).permute(2, 0, 3, 1, 4)
        h = F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(-1, frames, C)
        h = self.out(h).reshape(-1, H, W, frames, C).permute(0, 3, 4, 1, 2).reshape(BT, C, H, W)
        return x + h


class TinyUNet(nn.Module):
    """Three-level UNet on [B·T, C, h, w] frames with temporal mixing (module docstring)."""

    def __init__(self, cin: int, cout: int, channels: tuple[int, int, int], heads: int):
        super().__init__()
        c0, c1, c2 = channels
        emb = 4 * c0
        self.emb_dim = emb
        self.embed = nn.Sequential(nn.Linear(c0, emb), nn.SiLU(), nn.Linear(emb, emb))
        self.conv_in = nn.Conv2d(cin, c0, 3, padding=1)
        self.enc0, self.tconv0 = ResBlock(c0, c0, emb), TemporalConv(c0)
        self.down0 = nn.Conv2d(c0, c1, 3, stride=2, padding=1)
        self.enc1, self.tattn1 = ResBlock(c1, c1, emb), TemporalAttention(c1, heads)
        self.down1 = nn.Conv2d(c1, c2, 3, stride=2, padding=1)
        self.mid1, self.tattn_mid, self.mid2 = ResBlock(c2, c2, emb), TemporalAttention(c2, heads), ResBlock(c2, c2, emb)
        self.up1 = nn.Conv2d(c2, c1, 3, padding=1)
        self.dec1, self.tattn_dec1 = ResBlock(2 * c1, c1, emb), TemporalAttention(c1, heads)
        self.up0 = nn.Conv2d(c1, c0, 3, padding=1)
        self.dec0, self.tconv_dec0 = ResBlock(2 * c0, c0, emb), TemporalConv(c0)
        self.norm_out = nn.GroupNorm(_groups(c0), c0)
        self.conv_out = nn.Conv2d(c0, cout, 3, padding=1)
        nn.init.zeros_(self.conv_out.weight)
        nn.init.zeros_(self.conv_out.bias)
        self.c0 = c0

    def forward(self, x: torch.Tensor, sigma: torch.Tensor, frames: int) -> torch.Tensor:
        emb = self.embed(sinusoidal(1000.0 * sigma, self.c0)).repeat_interleave(frames, 0)
        h0 = self.tconv0(self.enc0(self.conv_in(x), emb), frames)
        h1 = self.tattn1(self.enc1(self.down0(h0), emb), frames)
        m = self.mid1(self.down1(h1), emb)
        m = self.mid2(self.tattn_mid(m, frames), emb)
        u1 = self.up1(F.interpolate(m, size=h1.shape[-2:], mode="nearest"))
        u1 = self.tattn_dec1(self.dec1(torch.cat([u1, h1], 1), emb), frames)
        u0 = self.up0(F.interpolate(u1, size=h0.shape[-2:], mode="nearest"))
        u0 = self.tconv_dec0(self.dec0(torch.cat([u0, h0], 1), emb), frames)
        return self.conv_out(F.silu(self.norm_out(u0)))


class TinyBackbone(Backbone):
    """The CPU backbone. resolution: latent texture size (divisible by 4·patch);
    patch: pixel-unshuffle factor in front of the UNet (None: resolution // 32, so the UNet
    runs at 32² — its step cost — whatever the resolution); channels: the UNet's three widths;
    heads: temporal attention heads; latent_scale: residual units per latent unit;
    world_normals: also condition on the world-frame normal maps (+3 channels);
    prediction: "sample" (x̂0, see the module docstring) or "velocity"."""

    name = "tiny"

    def __init__(self, resolution: int = 64, patch: int | None = None,
                 channels: tuple[int, int, int] = (32, 64, 128),
                 heads: int = 4, latent_scale: float = 0.1, world_normals: bool = True,
                 prediction: str = "sample"):
        super().__init__()
        patch = max(1, resolution // 32) if patch is None else patch
        if resolution % (4 * patch):
            raise ValueError(f"tiny backbone resolution {resolution} is not divisible by 4·patch = {4 * patch}")
        self.resolution, self.patch = int(resolution), int(patch)
        self.channels, self.heads = tuple(int(c) for c in channels), int(heads)
        self.latent_scale = float(latent_scale)
        self.world_normals = bool(world_normals)
        if prediction not in ("sample", "velocity"):
            raise ValueError(f"tiny backbone prediction '{prediction}' is not 'sample' or 'velocity'")
        self.prediction = prediction
        p2 = self.patch**2
        cond = COND_CHANNELS + 3 * self.world_normals
        self.unet = TinyUNet((3 + cond) * p2, 3 * p2, self.channels, self.heads)

    def config(self) -> dict:
        return {"resolution": self.resolution, "patch": self.patch, "channels": list(self.channels),
                "heads": self.heads, "latent_scale": self.latent_scale, "world_normals": self.world_normals,
                "prediction": self.prediction}

    def encode(self, color: torch.Tensor, identity: torch.Tensor) -> torch.Tensor:
        residual = _frames(color, self.resolution) - resize_texture(identity, self.resolution)[:, None]
        return residual / self.latent_scale

    def decode(self, latents: torch.Tensor, identity: torch.Tensor) -> torch.Tensor:
        B, T = latents.shape[:2]
        residual = upsample_residual((latents * self.latent_scale).flatten(0, 1), identity.shape[-1])
        return identity[:, None] + residual.unflatten(0, (B, T))

    def condition(self, identity: torch.Tensor, identity_normal: torch.Tensor,
                  normals: torch.Tensor, root_rotation: torch.Tensor | None = None) -> torch.Tensor:
        T = normals.shape[1]
        static = resize_texture(torch.cat([identity, identity_normal], 1), self.resolution)
        posed = _frames(normals, self.resolution)
        parts = [static[:, None].expand(-1, T, -1, -1, -1), posed]
        if self.world_normals and root_rotation is not None:
            parts.append(light_frame_normals(posed, root_rotation))
        elif self.world_normals:
            parts.append(posed)
        return torch.cat(parts, 2)

    def velocity(self, latents: torch.Tensor, sigma: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        B, T = latents.shape[:2]
        x = torch.cat([latents, cond.to(latents.dtype)], 2).flatten(0, 1)
        x = F.pixel_unshuffle(x, self.patch) if self.patch > 1 else x
        v = self.unet(x, sigma.to(latents.dtype), T)
        out = (F.pixel_shuffle(v, self.patch) if self.patch > 1 else v).unflatten(0, (B, T))
        if self.prediction == "velocity":
            return out
        s = sigma.to(latents.dtype).clamp_min(SIGMA_MIN).reshape(B, 1, 1, 1, 1)
        return (latents - out) / s

    def sigma_weight(self, sigma: torch.Tensor) -> torch.Tensor:
        """σ² for sample prediction (the loss becomes the x̂0 error), else 1."""
        return sigma.square() if self.prediction == "sample" else torch.ones_like(sigma)

    def loss_weight(self, valid: torch.Tensor) -> torch.Tensor:
        return (resize_texture(valid.float()[None, None], self.resolution)[0, 0] > 0).float()

    def trainable_state_dict(self) -> dict[str, torch.Tensor]:
        return dict(self.state_dict())

    def load_trainable_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.load_state_dict(state)
