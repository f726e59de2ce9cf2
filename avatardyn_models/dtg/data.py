"""Training data of the DTG: texture videos + their motion, and random windows over them.

A source is any of
- a dataset root: `textures/` (from `dyna embed-textures`) + `track/body.npz`;
- a synthetic capture root: `gt/textures/` + `gt/body.npz` (ground truth);
- a texture folder itself, with the body file at `../track/body.npz` or `../body.npz`.

Each source is loaded once into memory at the working resolution (`TextureSequence`).
The conditioning normals are recomputed from the pose (see `conditioning`), matched to the
texture frames by frame number.

Augmentation keeps texels aligned: only a per-window colour gain + offset, applied to the
frames *and* the identity alike. No temporal reversal: the cloth lags the pose (a
low-pass of joint angle and angular velocity), so a reversed clip shows cloth that *leads*
the motion and helical folds whose orientation follows the wrong velocity history — it
would teach non-physical dynamics. No mirroring (the UV layout is not symmetric) and no
temporal resampling (it changes the velocities the dynamics depend on).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from avatardyn_models.dtg.backbones.tiny import resize_texture
from avatardyn_models.dtg.conditioning import load_motion, motion_normal_maps, motion_root_rotations
from dynahuman_tools.errors import DatasetError
from dynahuman_tools.texture.video import TextureVideo

_SOURCE_FIX = ("pass a dataset with `textures/` and `track/body.npz` (run `dyna track` and "
               "`dyna embed-textures`), or a `dyna synth` capture with `gt/textures/`")


@dataclass
class TextureSequence:
    """One texture video in memory at resolution r.

    color [F,3,r,r] sRGB, normals [F,3,r,r] bare-body normal maps (root frame),
    root_rotation [F,3,3] (root frame → world), identity [3,r,r], identity_normal [3,r,r],
    valid [r,r] bool, frames [F], name (its folder)."""

    color: torch.Tensor
    normals: torch.Tensor
    root_rotation: torch.Tensor
    identity: torch.Tensor
    identity_normal: torch.Tensor
    valid: torch.Tensor
    frames: list[int]
    name: str

    def __len__(self) -> int:
        return len(self.frames)


def resolve_source(path: str | Path) -> tuple[Path, Path]:
    """(texture folder, body .npz) of a source (module docstring); DatasetError otherwise."""
    path = Path(path)
    candidates = [(path / "textures", path / "track" / "body.npz"),
                  (path / "gt" / "textures", path / "gt" / "body.npz"),
                  (path, path.parent / "track" / "body.npz"),
                  (path, path.parent / "body.npz")]
    for textures, body in candidates:
        if (textures / "index.json").is_file():
            if body.is_file():
                return textures, body
            raise DatasetError("texture video found but no pose file beside it", path=body,
                               fix=_SOURCE_FIX)
    raise DatasetError("no texture video (index.json) in textures/, gt/textures/ or the folder itself",
                       path=path, fix=_SOURCE_FIX)


def load_sequence(path: str | Path, body, resolution: int) -> TextureSequence:
    """Read a source (all frames) at `resolution`, with normal maps from its poses."""
    textures, body_file = resolve_source(path)
    motion = load_motion(body_file)
    with TextureVideo(textures, body, layers=("color", "normal")) as video:
        R = video.resolution
        position = {int(f): i for i, f in enumerate(motion.frames)}
        missing = [f for f in video.frames if f not in position]
        if missing:
            raise DatasetError(f"{len(missing)} texture frame(s) have no pose, first {missing[0]}",
                               path=body_file, fix="re-run `dyna track` over all frames, then re-embed")
        color = torch.stack([resize_texture(video[i][None, :3], resolution)[0] for i in range(len(video))])
        identity = resize_texture(video.identity()[None], resolution)[0]
        valid = video.valid()
        frames = list(video.frames)
    pick = np.array([position[f] for f in frames])
    motion.pose, motion.transl = motion.pose[pick], motion.transl[pick]
    normals = resize_texture(motion_normal_maps(body, motion, R), resolution)
    valid_r = resize_texture(valid.float()[None, None], resolution)[0, 0] > 0.5
    return TextureSequence(color, normals, motion_root_rotations(body, motion), identity[:3], identity[3:6],
                           valid_r, frames, str(textures))


def color_jitter(color: torch.Tensor, identity: torch.Tensor, generator: torch.Generator,
                 strength: float = 0.1) -> tuple[torch.Tensor, torch.Tensor]:
    """The same per-channel gain (1 ± strength) and offset (± strength/4) on a window's
    frames [B,T,3,r,r] and identity [B,3,r,r] (so the residual keeps its structure)."""
    B = color.shape[0]
    gain = 1.0 + strength * (2 * torch.rand(B, 3, 1, 1, generator=generator) - 1)
    offset = 0.25 * strength * (2 * torch.rand(B, 3, 1, 1, generator=generator) - 1)
    return color * gain[:, None] + offset[:, None], identity * gain + offset


@dataclass
class Batch:
    """color [B,T,3,r,r], normals [B,T,3,r,r], identity [B,3,r,r], identity_normal
    [B,3,r,r], valid [B,r,r] bool, root_rotation [B,T,3,3]."""

    color: torch.Tensor
    normals: torch.Tensor
    identity: torch.Tensor
    identity_normal: torch.Tensor
    valid: torch.Tensor
    root_rotation: torch.Tensor


class WindowSampler:
    """Random `window`-frame clips from sequences (a sequence drawn in proportion to its
    number of windows), with colour jitter of `jitter` strength (0: off)."""

    def __init__(self, sequences: list[TextureSequence], window: int, *, jitter: float = 0.1, seed: int = 0):
        short = [s for s in sequences if len(s) < window]
        if short:
            raise DatasetError(f"texture video has {len(short[0])} frames, fewer than the window of {window}",
                               path=short[0].name, fix=f"train with `--window {len(short[0])}` or less")
        self.sequences, self.window, self.jitter = sequences, int(window), float(jitter)
        counts = torch.tensor([len(s) - window + 1 for s in sequences], dtype=torch.float64)
        self.weights = counts / counts.sum()
        self.generator = torch.Generator().manual_seed(seed)

    def sample(self, batch: int) -> Batch:
        picks = torch.multinomial(self.weights, batch, replacement=True, generator=self.generator)
        parts = []
        for k in picks.tolist():
            seq = self.sequences[k]
            s = int(torch.randint(0, len(seq) - self.window + 1, (1,), generator=self.generator))
            parts.append((seq.color[s:s + self.window], seq.normals[s:s + self.window], seq.identity,
                          seq.identity_normal, seq.valid, seq.root_rotation[s:s + self.window]))
        color, normals, identity, identity_normal, valid, rotation = (torch.stack(x) for x in zip(*parts))
        if self.jitter > 0:
            color, identity = color_jitter(color, identity, self.generator, self.jitter)
        return Batch(color, normals, identity, identity_normal, valid, rotation)

    def state(self) -> torch.Tensor:
        return self.generator.get_state()

    def set_state(self, state: torch.Tensor) -> None:
        self.generator.set_state(state)
