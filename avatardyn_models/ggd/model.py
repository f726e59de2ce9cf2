"""The Generalized Gaussian Decoder: a UNet from a texture + normal map to texel Gaussians.

    config = GGDConfig(resolution=256, topology_id=body.topology_id, body_model="anny")
    model = GGDecoder(config)
    raw = model(x)                          # x [B,6,R,R]: texture RGB + root-normalized normals
    params = model.texel_params(raw, x, texels)     # TexelParams, one entry per texel
    model.save_pretrained("runs/ggd/checkpoint")    # config.json + model.safetensors
    model = GGDecoder.from_pretrained("runs/ggd/checkpoint", expect=config)

Output channels per texel (`texel_gaussians.PARAM_CHANNELS`): offset δ (3, scaled by
`offset_scale` meters), rotation quaternion (4, added to the identity), log-scale (3, in
footprints, offset by `init_log_scale`), opacity logit (1, offset by `init_opacity_logit`),
colour logit (3; with `color_skip` added to the logit of the input texture's RGB, so an
untrained decoder already shows the texture). The last convolution starts at zero, so
training starts from Gaussians sitting on the surface with the texture's colours.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

from dynahuman_tools.errors import DynaError
from dynahuman_tools.io import atomic_path, write_json

from .texel_gaussians import NUM_PARAM_CHANNELS, PARAM_CHANNELS, TexelGaussians, TexelParams

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
INPUTS = ("dynamic", "static")


@dataclass
class GGDConfig:
    """Everything that fixes the decoder's architecture and what it decodes.

    resolution: texture size R; topology_id / body_model: the body topology the texel
    layout belongs to; input: "dynamic" (the frame's texture) or "static" (the identity
    texture: the baseline); base_channels × channel_mults: widths per UNet level (one
    stride-2 downsampling between levels); blocks_per_level: residual blocks per level;
    groups: GroupNorm groups.
    """

    resolution: int = 256
    topology_id: str = ""
    body_model: str = ""
    input: str = "dynamic"
    in_channels: int = 6
    base_channels: int = 32
    channel_mults: list[int] = field(default_factory=lambda: [1, 2, 4, 4])
    blocks_per_level: int = 1
    groups: int = 8
    offset_scale: float = 0.02
    init_log_scale: float = -0.7
    init_opacity_logit: float = 2.0
    color_skip: bool = True

    def __post_init__(self):
        self.channel_mults = [int(m) for m in self.channel_mults]
        if self.input not in INPUTS:
            raise ValueError(f"GGDConfig.input={self.input!r}: expected one of {INPUTS}")
        if self.resolution % 2 ** (len(self.channel_mults) - 1):
            raise ValueError(f"GGDConfig.resolution={self.resolution} is not divisible by "
                             f"2^{len(self.channel_mults) - 1} (one halving per extra level)")
        for c in (self.base_channels * m for m in self.channel_mults):
            if c % self.groups:
                raise ValueError(f"{c} channels are not divisible into {self.groups} groups")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> GGDConfig:
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown GGDConfig field(s) {unknown}")
        return cls(**data)


class ResBlock(nn.Module):
    """GroupNorm → SiLU → conv, twice, plus a (1×1-projected) skip."""

    def __init__(self, c_in: int, c_out: int, groups: int):
        super().__init__()
        self.norm1 = nn.GroupNorm(min(groups, c_in), c_in)
        self.conv1 = nn.Conv2d(c_in, c_out, 3, padding=1)
        self.norm2 = nn.GroupNorm(groups, c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, padding=1)
        self.skip = nn.Conv2d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: Tensor) -> Tensor:
        h = self.conv1(nn.functional.silu(self.norm1(x)))
        h = self.conv2(nn.functional.silu(self.norm2(h)))
        return self.skip(x) + h


class GGDecoder(nn.Module):
    """UNet Φ: [B, in_channels, R, R] → [B, 14, R, R] raw per-texel Gaussian parameters."""

    def __init__(self, config: GGDConfig):
        super().__init__()
        self.config = config
        widths = [config.base_channels * m for m in config.channel_mults]
        g = config.groups
        self.stem = nn.Conv2d(config.in_channels, widths[0], 3, padding=1)
        self.down = nn.ModuleList()
        self.downsample = nn.ModuleList()
        c = widths[0]
        for level, w in enumerate(widths):
            blocks = []
            for _ in range(config.blocks_per_level):
                blocks.append(ResBlock(c, w, g))
                c = w
            self.down.append(nn.Sequential(*blocks))
            if level < len(widths) - 1:
                self.downsample.append(nn.Conv2d(c, c, 3, stride=2, padding=1))
        self.mid = ResBlock(c, c, g)
        self.up = nn.ModuleList()
        self.upsample = nn.ModuleList()
        for level in reversed(range(len(widths))):
            w = widths[level]
            blocks = [ResBlock(c + w, w, g)]
            blocks += [ResBlock(w, w, g) for _ in range(config.blocks_per_level - 1)]
            self.up.append(nn.Sequential(*blocks))
            c = w
            if level > 0:
                self.upsample.append(nn.Conv2d(c, widths[level - 1], 3, padding=1))
                c = widths[level - 1]
        self.head_norm = nn.GroupNorm(g, c)
        self.head = nn.Conv2d(c, NUM_PARAM_CHANNELS, 3, padding=1)
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def forward(self, x: Tensor) -> Tensor:
        """x [B, in_channels, R, R] → [B, 14, R, R] (see the module docstring)."""
        R = self.config.resolution
        if x.shape[1:] != (self.config.in_channels, R, R):
            raise ValueError(f"GGDecoder expects [B, {self.config.in_channels}, {R}, {R}], "
                             f"got {list(x.shape)}")
        h = self.stem(x)
        skips = []
        for level, blocks in enumerate(self.down):
            h = blocks(h)
            skips.append(h)
            if level < len(self.downsample):
                h = self.downsample[level](h)
        h = self.mid(h)
        for i, blocks in enumerate(self.up):
            h = blocks(torch.cat([h, skips.pop()], 1))
            if i < len(self.upsample):
                h = self.upsample[i](nn.functional.interpolate(h, scale_factor=2.0, mode="nearest"))
        return self.head(nn.functional.silu(self.head_norm(h)))

    def texel_params(self, raw: Tensor, x: Tensor, texels: TexelGaussians) -> TexelParams:
        """Raw output [B,14,R,R] + the input x → activated-ready `TexelParams` per texel."""
        cfg = self.config
        per_texel = texels.gather(raw)  # [B,N,14]
        parts = dict(zip(PARAM_CHANNELS, per_texel.split(list(PARAM_CHANNELS.values()), -1)))
        identity = parts["rotation"].new_tensor([1.0, 0.0, 0.0, 0.0])
        color = parts["color"]
        if cfg.color_skip:
            rgb = texels.gather(x[:, :3]).clamp(1e-3, 1.0 - 1e-3)
            color = color + torch.logit(rgb)
        return TexelParams(
            offset=parts["offset"] * cfg.offset_scale,
            rotation=parts["rotation"] + identity,
            log_scale=parts["log_scale"] + cfg.init_log_scale,
            opacity_logit=parts["opacity"][..., 0] + cfg.init_opacity_logit,
            color_logit=color,
        )

    def save_pretrained(self, folder: str | Path) -> Path:
        """Write `config.json` and `model.safetensors` into `folder` (atomically each)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        write_json(folder / CONFIG_NAME, self.config.to_dict())
        with atomic_path(folder / WEIGHTS_NAME) as tmp:
            save_file({k: v.detach().contiguous().cpu() for k, v in self.state_dict().items()},
                      str(tmp), metadata={"format": "ggd", "config": json.dumps(self.config.to_dict())})
        return folder

    @classmethod
    def from_pretrained(cls, folder: str | Path, *, expect: dict | GGDConfig | None = None,
                        device: torch.device | str = "cpu") -> GGDecoder:
        """Load a decoder saved by `save_pretrained`.

        expect: fields the checkpoint must match (e.g. resolution, topology_id, or a whole
        `GGDConfig`); a mismatch raises DynaError naming the field and both values.
        """
        folder = Path(folder)
        config = read_config(folder)
        check_config(config, expect, folder / CONFIG_NAME)
        model = cls(config)
        path = folder / WEIGHTS_NAME
        if not path.is_file():
            raise DynaError("no decoder weights", path=path,
                            fix="point at a checkpoint folder written by `dyna train ggd`")
        state = load_file(str(path), device=str(device))
        mine = model.state_dict()
        wrong = [k for k in mine if k not in state or state[k].shape != mine[k].shape]
        extra = [k for k in state if k not in mine]
        if wrong or extra:
            raise DynaError(
                f"weights do not fit the configured network ({len(wrong)} missing/mis-shaped, "
                f"{len(extra)} unexpected tensors, e.g. {(wrong + extra)[0]})", path=path,
                fix="the weights and config.json come from different runs; use a matching pair")
        model.load_state_dict(state)
        return model.to(device)


def read_config(folder: str | Path) -> GGDConfig:
    """`<folder>/config.json` → GGDConfig; DynaError naming the file if absent or invalid."""
    path = Path(folder) / CONFIG_NAME
    if not path.is_file():
        raise DynaError("no decoder config", path=path,
                        fix="point at a checkpoint folder written by `dyna train ggd`")
    try:
        return GGDConfig.from_dict(json.loads(path.read_text(encoding="utf-8")))
    except (json.JSONDecodeError, TypeError, ValueError) as e:
        raise DynaError(f"not a valid decoder config ({e})", path=path,
                        fix="point at a checkpoint folder written by `dyna train ggd`") from None


def check_config(config: GGDConfig, expect: dict | GGDConfig | None, path: Path) -> None:
    """Raise DynaError when `config` differs from `expect` in any field `expect` names."""
    if expect is None:
        return
    wanted = expect.to_dict() if isinstance(expect, GGDConfig) else dict(expect)
    have = config.to_dict()
    diffs = [f"{k}: checkpoint {have.get(k)!r}, expected {v!r}"
             for k, v in wanted.items() if have.get(k) != v]
    if diffs:
        raise DynaError(f"checkpoint does not match ({'; '.join(diffs)})", path=path,
                        fix="use a checkpoint trained for this body topology, resolution and "
                        "network, or start a new run (a different --name)")
