"""The DTG backbones behind one interface: `tiny` (CPU, from scratch) and `wan` (Wan 2.1 + LoRA).

A backbone owns its *latent space*: `encode` maps a texture video to latents
[B, T', C, h, w] (frame-major, so the sampler slices windows on dim 1 for both), and
`condition` maps the identity texture + normal-map stack to condition latents aligned
frame-for-frame with them. The flow (`avatardyn_models.dtg.flow`) runs in that space.

    backbone = build_backbone("tiny", {"resolution": 64})
    z0 = backbone.encode(color, identity)             # [B,T,3,R,R], [B,3,R,R] → latents
    cond = backbone.condition(identity, id_normal, normals, root_rotation)
    v = backbone.velocity(z_t, sigma, cond)           # same shape as z0
    color = backbone.decode(z0, identity)             # → [B,T,3,R,R]
"""

from __future__ import annotations

import abc
from typing import Any

import torch
from torch import nn


class Backbone(nn.Module, metaclass=abc.ABCMeta):
    """What the DTG trainer and sampler need from a denoiser.

    frame_step, frame_offset: valid frame counts are frame_step·k + frame_offset (tiny:
    any; Wan: 4k+1). `latent_frames(T)` is the latent length for T frames.
    """

    name: str
    frame_step: int = 1
    frame_offset: int = 0

    @abc.abstractmethod
    def config(self) -> dict[str, Any]:
        """JSON-serialisable arguments that rebuild this backbone (with `build_backbone`)."""

    @abc.abstractmethod
    def encode(self, color: torch.Tensor, identity: torch.Tensor) -> torch.Tensor:
        """color [B,T,3,R,R] sRGB, identity [B,3,R,R] → latents [B,T',C,h,w]."""

    @abc.abstractmethod
    def decode(self, latents: torch.Tensor, identity: torch.Tensor) -> torch.Tensor:
        """latents [B,T',C,h,w], identity [B,3,R,R] → color [B,T,3,R,R] at the identity's R."""

    @abc.abstractmethod
    def condition(
        self, identity: torch.Tensor, identity_normal: torch.Tensor, normals: torch.Tensor,
        root_rotation: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """identity colour [B,3,R,R] + its normal map [B,3,R,R] + posed root-normalized
        normal maps [B,T,3,R,R] (+ the root rotations [B,T,3,3], None: identity, i.e. the
        body keeps the identity's facing) → condition latents [B,T',Cc,h,w]."""

    @abc.abstractmethod
    def velocity(self, latents: torch.Tensor, sigma: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """Predicted flow velocity for noisy latents [B,T',C,h,w] at noise levels σ [B]."""

    @abc.abstractmethod
    def loss_weight(self, valid: torch.Tensor) -> torch.Tensor:
        """[R,R] bool valid texels → [h,w] float weight of the latent positions in the loss."""

    def sigma_weight(self, sigma: torch.Tensor) -> torch.Tensor:
        """[B] per-sample weight of the velocity loss at noise levels σ [B] (1: plain
        rectified flow)."""
        return torch.ones_like(sigma)

    @abc.abstractmethod
    def trainable_state_dict(self) -> dict[str, torch.Tensor]:
        """The tensors training changes (all of them for tiny; LoRA + patch embedding for Wan)."""

    @abc.abstractmethod
    def load_trainable_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Load what `trainable_state_dict` returned."""

    def latent_frames(self, frames: int) -> int:
        return (frames - self.frame_offset) // self.frame_step + self.frame_offset

    def check_frames(self, frames: int) -> None:
        if frames < 1 or (frames - self.frame_offset) % self.frame_step:
            raise ValueError(f"the {self.name} backbone needs {self.frame_step}k+"
                             f"{self.frame_offset} frames, got {frames}")


def build_backbone(name: str, config: dict[str, Any] | None = None) -> Backbone:
    """A backbone by name ("tiny" | "wan") from its `config()` dictionary."""
    config = dict(config or {})
    if name == "tiny":
        from avatardyn_models.dtg.backbones.tiny import TinyBackbone

        return TinyBackbone(**config)
    if name == "wan":
        from avatardyn_models.dtg.backbones.wan import WanBackbone

        return WanBackbone.from_config(config)
    raise ValueError(f"unknown DTG backbone '{name}'; choose 'tiny' or 'wan'")


__all__ = ["Backbone", "build_backbone"]
