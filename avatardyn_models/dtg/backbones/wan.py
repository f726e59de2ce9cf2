"""`wan`: the paper's backbone — Wan 2.1 T2V (diffusers) + LoRA, conditioned on channels.

    backbone = WanBackbone.from_pretrained("models/Wan2.1-T2V-1.3B-Diffusers")

Loads `transformer/` (`WanTransformer3DModel`) and `vae/` (`AutoencoderKLWan`) from a
LOCAL diffusers folder (`local_files_only`: nothing is downloaded). The texture video is
VAE-encoded (16 latent channels, 4× in time, 8× in space; frame counts 4k+1); the
identity texture (one frame, repeated over the latent frames) and the normal-map stack are
VAE-encoded too and concatenated on channels, so the patch embedding grows from 16 to 48
input channels. The new input weights start at zero, so at step 0 the model is exactly
the pretrained one. Training updates a LoRA (peft, rank 32 on attention q/k/v/out and the
FFN projections) plus the patch embedding; everything else is frozen. With
`dtype="bfloat16"` (GPU training) the frozen weights are bfloat16 and the transformer runs
under bfloat16 autocast, but the trained tensors stay float32: an AdamW step of lr 1e-4 on
a weight of 0.05 is below half of bfloat16's spacing there (2.4e-4, 8-bit mantissa) and
would round away. There is no text
encoder: the prompt embedding is zeros [B, 512, text_dim], which is what Wan pipelines
pad prompts with. `lora_scale` scales the LoRA at sampling (paper: 1.0 monocular, 0.8
multi-view avatars).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file
from torch import nn

from avatardyn_models.dtg.backbones import Backbone
from avatardyn_models.dtg.backbones.tiny import resize_texture
from dynahuman_tools.errors import DynaError
from dynahuman_tools.io import atomic_path

LORA_TARGETS = ["to_q", "to_k", "to_v", "to_out.0", "ffn.net.0.proj", "ffn.net.2"]
LATENT_CHANNELS = 16
TEXT_TOKENS = 512

# Wan2.1-T2V-1.3B's transformer (for speed/memory checks with random weights).
WAN_1_3B = dict(patch_size=(1, 2, 2), num_attention_heads=12, attention_head_dim=128, in_channels=16,
                out_channels=16, text_dim=4096, freq_dim=256, ffn_dim=8960, num_layers=30,
                cross_attn_norm=True, qk_norm="rms_norm_across_heads", eps=1e-6, rope_max_seq_len=1024)
# Configs small enough for CPU tests.
TINY_TRANSFORMER = dict(patch_size=(1, 2, 2), num_attention_heads=2, attention_head_dim=12, in_channels=16,
                        out_channels=16, text_dim=32, freq_dim=256, ffn_dim=32, num_layers=2,
                        rope_max_seq_len=32)
TINY_VAE = dict(base_dim=3, z_dim=16, dim_mult=[1, 1, 1, 1], num_res_blocks=1,
                temperal_downsample=[False, True, True])

_PRETRAINED_FIX = ("pass --pretrained a local diffusers folder of Wan2.1-T2V-1.3B "
                   "(with transformer/ and vae/ subfolders); it is never downloaded")


def training_dtype(device: str) -> str:
    """The frozen weights' dtype for training on `device`: bfloat16 on CUDA, else float32."""
    return "bfloat16" if str(device).startswith("cuda") else "float32"


def write_random_pretrained(folder: str | Path, transformer: dict | None = None, vae: dict | None = None,
                            seed: int = 0) -> Path:
    """A diffusers folder (transformer/, vae/) with randomly initialised weights — for tests
    (tiny configs) and for timing the real architecture without its weights."""
    from diffusers import AutoencoderKLWan, WanTransformer3DModel

    torch.manual_seed(seed)
    folder = Path(folder)
    WanTransformer3DModel(**(transformer or TINY_TRANSFORMER)).save_pretrained(folder / "transformer")
    AutoencoderKLWan(**(vae or TINY_VAE)).save_pretrained(folder / "vae")
    return folder


def expand_patch_embedding(transformer, in_channels: int) -> None:
    """Grow the transformer's input channels, new weights zero (output unchanged at step 0).

    `from_pretrained(..., ignore_mismatched_sizes=True)` cannot do this for Wan, so the
    Conv3d is rebuilt and the config updated by hand."""
    old = transformer.patch_embedding
    if old.in_channels == in_channels:
        return
    new = nn.Conv3d(in_channels, old.out_channels, kernel_size=old.kernel_size, stride=old.stride,
                    device=old.weight.device, dtype=old.weight.dtype)
    with torch.no_grad():
        new.weight.zero_()
        new.weight[:, :old.in_channels] = old.weight
        new.bias.copy_(old.bias)
    transformer.patch_embedding = new
    transformer.register_to_config(in_channels=in_channels)


def save_trainable(path: str | Path, state: dict[str, torch.Tensor]) -> Path:
    """LoRA + patch embedding tensors → safetensors, atomically."""
    with atomic_path(path) as tmp:
        save_file({k: v.detach().cpu().contiguous() for k, v in state.items()}, str(tmp))
    return Path(path)


def load_trainable(path: str | Path) -> dict[str, torch.Tensor]:
    path = Path(path)
    if not path.is_file():
        raise DynaError("no LoRA weights file", path=path, fix="pass the run's ema.safetensors")
    return load_file(str(path))


class WanBackbone(Backbone):
    """Wan transformer + VAE with the channel-concatenated conditions (module docstring)."""

    name = "wan"

    def __init__(self, transformer, vae, *, pretrained: str, lora_rank: int = 32, lora_alpha: float | None = None,
                 resolution: int = 256, gradient_checkpointing: bool = True, dtype: str = "float32",  # "bfloat16" on GPU
                 lora_scale: float = 1.0):
        super().__init__()
        from peft import LoraConfig

        self.pretrained, self.resolution = str(pretrained), int(resolution)
        self.lora_rank = int(lora_rank)
        self.lora_alpha = float(lora_alpha if lora_alpha is not None else lora_rank)
        self.dtype_name, self.lora_scale = dtype, float(lora_scale)
        self.gradient_checkpointing = bool(gradient_checkpointing)
        self.frame_step = 2 ** sum(bool(t) for t in vae.config.temperal_downsample)
        self.frame_offset = 1
        self.spatial = 2 ** (len(vae.config.dim_mult) - 1)
        if self.resolution % (2 * self.spatial):
            raise ValueError(f"wan resolution {self.resolution} must be a multiple of {2 * self.spatial}")
        vae.requires_grad_(False)
        transformer.requires_grad_(False)
        expand_patch_embedding(transformer, 3 * LATENT_CHANNELS)
        transformer.add_adapter(LoraConfig(r=self.lora_rank, lora_alpha=self.lora_alpha,
                                           init_lora_weights=True, target_modules=LORA_TARGETS))
        transformer.patch_embedding.requires_grad_(True)
        for p in transformer.parameters():
            if p.requires_grad:
                p.data = p.data.float()
        if self.gradient_checkpointing:
            transformer.enable_gradient_checkpointing()
        self.transformer, self.vae = transformer, vae
        self.register_buffer("latents_mean", torch.tensor(vae.config.latents_mean).float(), persistent=False)
        self.register_buffer("latents_std", torch.tensor(vae.config.latents_std).float(), persistent=False)

    @classmethod
    def from_pretrained(cls, pretrained: str | Path, **kwargs) -> WanBackbone:
        from diffusers import AutoencoderKLWan, WanTransformer3DModel

        folder = Path(pretrained)
        for sub in ("transformer", "vae"):
            if not (folder / sub / "config.json").is_file():
                raise DynaError(f"no {sub}/config.json in the Wan folder", path=folder / sub, fix=_PRETRAINED_FIX)
        # Loading in the target dtype keeps diffusers' float32-only modules in float32.
        dtype = getattr(torch, kwargs.get("dtype", "float32"))
        transformer = WanTransformer3DModel.from_pretrained(folder, subfolder="transformer",
                                                            local_files_only=True, torch_dtype=dtype)
        vae = AutoencoderKLWan.from_pretrained(folder, subfolder="vae", local_files_only=True, torch_dtype=dtype)
        return cls(transformer, vae, pretrained=str(folder), **kwargs)

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> WanBackbone:
        config = dict(config)
        if "pretrained" not in config:
            raise DynaError("the wan backbone needs a pretrained folder", path=None, fix=_PRETRAINED_FIX)
        return cls.from_pretrained(config.pop("pretrained"), **config)

    def config(self) -> dict:
        return {"pretrained": self.pretrained, "lora_rank": self.lora_rank, "lora_alpha": self.lora_alpha,
                "resolution": self.resolution, "gradient_checkpointing": self.gradient_checkpointing,
                "dtype": self.dtype_name, "lora_scale": self.lora_scale}

    @property
    def compute_dtype(self) -> torch.dtype:
        """dtype of the frozen weights and of the forward pass (trained tensors: float32)."""
        return getattr(torch, self.dtype_name)

    @torch.no_grad()
    def _encode_video(self, video: torch.Tensor) -> torch.Tensor:
        """[B,T,3,R,R] in [-1,1] → normalised latents [B,T',16,h,w]."""
        B, T = video.shape[:2]
        x = resize_texture(video.flatten(0, 1), self.resolution).unflatten(0, (B, T))
        z = self.vae.encode(x.permute(0, 2, 1, 3, 4).to(self.compute_dtype)).latent_dist.mean.float()
        z = (z - self.latents_mean[:, None, None, None]) / self.latents_std[:, None, None, None]
        return z.permute(0, 2, 1, 3, 4)

    def encode(self, color: torch.Tensor, identity: torch.Tensor) -> torch.Tensor:
        self.check_frames(color.shape[1])
        return self._encode_video(color * 2 - 1)

    @torch.no_grad()
    def decode(self, latents: torch.Tensor, identity: torch.Tensor) -> torch.Tensor:
        z = latents.permute(0, 2, 1, 3, 4).float()
        z = z * self.latents_std[:, None, None, None] + self.latents_mean[:, None, None, None]
        video = self.vae.decode(z.to(self.compute_dtype)).sample.float().permute(0, 2, 1, 3, 4)
        B, T = video.shape[:2]
        video = resize_texture(video.flatten(0, 1), identity.shape[-1]).unflatten(0, (B, T))
        return (video + 1) / 2

    def condition(self, identity: torch.Tensor, identity_normal: torch.Tensor,
                  normals: torch.Tensor, root_rotation: torch.Tensor | None = None) -> torch.Tensor:
        """The paper's condition (root-normalized normals only, 48 input channels):
        `root_rotation` is not used — the pretrained video prior sees the identity's
        lighting and, unlike tiny, gets no light-frame normals."""
        self.check_frames(normals.shape[1])
        ident = self._encode_video(identity[:, None] * 2 - 1)
        motion = self._encode_video(normals)
        return torch.cat([ident.expand(-1, motion.shape[1], -1, -1, -1), motion], 2)

    def velocity(self, latents: torch.Tensor, sigma: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        x = torch.cat([latents, cond], 2).permute(0, 2, 1, 3, 4).to(self.compute_dtype)
        B = x.shape[0]
        text = torch.zeros(B, TEXT_TOKENS, self.transformer.config.text_dim, dtype=x.dtype, device=x.device)
        mixed = self.compute_dtype != torch.float32
        with torch.autocast(x.device.type, dtype=self.compute_dtype, enabled=mixed):
            out = self.transformer(x, timestep=(sigma * 1000).to(x.device), encoder_hidden_states=text,
                                   attention_kwargs={"scale": self.lora_scale}, return_dict=False)[0]
        return out.float().permute(0, 2, 1, 3, 4)

    def loss_weight(self, valid: torch.Tensor) -> torch.Tensor:
        size = self.resolution // self.spatial
        return (resize_texture(valid.float()[None, None], size)[0, 0] > 0).float()

    def trainable_state_dict(self) -> dict[str, torch.Tensor]:
        from peft.utils import get_peft_model_state_dict

        state = {f"lora.{k}": v for k, v in get_peft_model_state_dict(self.transformer).items()}
        state.update({f"patch_embedding.{k}": v for k, v in self.transformer.patch_embedding.state_dict().items()})
        return state

    def load_trainable_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        from peft.utils import set_peft_model_state_dict

        lora = {k[len("lora."):]: v for k, v in state.items() if k.startswith("lora.")}
        patch = {k[len("patch_embedding."):]: v.float() for k, v in state.items()
                 if k.startswith("patch_embedding.")}
        result = set_peft_model_state_dict(self.transformer, lora)
        unexpected = getattr(result, "unexpected_keys", None)
        if unexpected:
            raise ValueError(f"LoRA weights do not fit this transformer: unexpected {unexpected[:3]}")
        self.transformer.patch_embedding.load_state_dict(patch)
