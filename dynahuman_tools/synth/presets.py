"""Named configurations of `dyna synth`.

- `demo`: 16 cameras on 3 rings, 60 frames at 30 fps (walk then reach), 384² (no SSAA:
  the 2-minute budget; `ssaa=2` averages 4 samples per pixel in linear light),
  256² GT textures, images textured from a 1024² albedo atlas — the toolkit's demo capture (budget: ≤ 2 min on 2 cores).
- `test`: 4 cameras, 6 frames, 128², 128² textures and atlas, no SSAA — for tests (≤ 20 s).
- `bench`: the demo's cameras and resolution over 24 frames of jog → wave (fast motion,
  the dynamics' lag is visible) — what `bench/bench_synth.py` times.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace


@dataclass(frozen=True)
class SynthConfig:
    """Everything that determines a synthetic capture (with the seeds, byte for byte)."""

    cameras: int = 16
    frames: int = 60
    resolution: int = 384
    fps: float = 30.0
    motions: tuple[str, ...] = ("walk", "reach")
    texture_resolution: int = 256
    atlas_resolution: int = 1024
    ssaa: int = 1
    distortion: bool = False
    jpeg_quality: int = 95
    seed: int = 0
    subject_seed: int | None = None
    preview: bool = False
    marker_layouts: tuple[str, ...] = field(default=("coco17_feet",))

    @property
    def subject(self) -> int:
        return self.seed if self.subject_seed is None else self.subject_seed

    def to_dict(self) -> dict:
        return {
            "cameras": self.cameras, "frames": self.frames, "resolution": self.resolution,
            "fps": self.fps, "motions": list(self.motions),
            "texture_resolution": self.texture_resolution,
            "atlas_resolution": self.atlas_resolution, "ssaa": self.ssaa,
            "distortion": self.distortion, "jpeg_quality": self.jpeg_quality,
            "seed": self.seed, "subject_seed": self.subject,
            "marker_layouts": list(self.marker_layouts),
        }


PRESETS = {
    "demo": SynthConfig(),
    "test": SynthConfig(cameras=4, frames=6, resolution=128, texture_resolution=128,
                        atlas_resolution=128, ssaa=1,
                        motions=("walk",)),
    "bench": SynthConfig(frames=24, motions=("jog", "wave")),
}


def preset(name: str, **overrides) -> SynthConfig:
    """The preset `name` with the non-None `overrides` applied (KeyError lists the names)."""
    if name not in PRESETS:
        raise KeyError(f"unknown preset '{name}'; choose from {', '.join(PRESETS)}")
    return replace(PRESETS[name], **{k: v for k, v in overrides.items() if v is not None})
