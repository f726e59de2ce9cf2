"""The static-texture baseline of the paper's ablation (a VAP-style regression).

Same network and trainer as the decoder, but the input texture is the *identity*
texture (constant over time) with the frame's posed normal map: whatever changes with
the pose (wrinkles, shading) must be regressed from the normals alone. Comparing it with
the dynamic-texture decoder on held-out cameras measures what dynamic textures add.

    result = train_static_baseline(data_sources, model_config, train_config)
"""

from __future__ import annotations

from dataclasses import replace

import torch
from torch import Tensor

from .model import GGDConfig


def static_texture_input(identity: Tensor, frame_texture: Tensor) -> Tensor:
    """[6,R,R] baseline input: identity colour (channels 0:3) + the frame's normals (3:6)."""
    return torch.cat([identity[:3], frame_texture[3:6]], 0)


def static_config(config: GGDConfig) -> GGDConfig:
    """The baseline's model config: `config` with input "static"."""
    return replace(config, input="static")


def train_static_baseline(sources, model_config: GGDConfig, train_config, **kwargs):
    """Train the baseline: `train_ggd` with the static input (same arguments, see there)."""
    from .train import train_ggd

    return train_ggd(sources, static_config(model_config), train_config, **kwargs)
