"""Named configurations of `dyna synth`.

- `demo`: 16 cameras on 3 rings (2°, 14°, 26° elevation, 4.5–5.5 m away, zoomed in until
  the whole motion fills the frame but for a 2% margin), 60 frames at 30 fps (walk then
  reach), 384² with 2× supersampling (a tent filter over 4× the samples, in linear light),
  256² GT textures, folds shaded and images textured from a 1024² atlas — the toolkit's
  demo capture (budget: ≤ 90 s on 2 cores).
- `test`: 4 cameras, 6 frames, 128², 128² textures and atlas — for tests (≤ 20 s). Its
  cameras keep `dome_cameras`' loose box framing (2.6–3.4 m, 40–52° field of view, the
  subject at ~70% of the height), which the pipeline's tests were tuned on.
- `bench`: the demo's cameras and resolution over 24 frames of jog → wave (fast motion,
  the dynamics' lag is visible) — what `bench/bench_synth.py` times.
- `fast10`, `fast15`, `fast25`, `fast30`, `fast60`: the same 2.4 s of fast motion
  (`motions.FAST_MOTIONS`: arm swing at 2.5 Hz → kicks → fast half turns → jumps) at 10, 15,
  25, 30 and 60 fps, so frames = fps × 2.4 — what `bench/bench_track.py` tracks at each
  frame rate. The demo's framing, textures and atlas, but 12 cameras at 320², like the
  capture of issue 18 on which tracking failed, for CPU time: synth → track of 10, 15, 25
  and 30 fps (192 frames) took 25 min on 2 shared cores. The demo-sized capture is
  `--cameras 16 --resolution 384`.

`at_fps` changes a config's frame rate and keeps its duration (what `dyna synth --fps`
does unless `--frames` is given).

`cloth_seed` (default: `seed`) draws the hidden cloth state alone: another value changes
the folds and nothing else (body, motion, cameras, backdrops).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from dynahuman_tools.synth.motions import FAST_MOTIONS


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
    ssaa: int = 2  # samples per pixel side; a power of two keeps masks the exact 1× silhouette
    distortion: bool = False
    jpeg_quality: int = 95
    seed: int = 0
    subject_seed: int | None = None
    cloth_seed: int | None = None
    # Framing: cameras `camera_distance` m away on rings at `ring_elevations` degrees zoom
    # in until the motion is `framing_margin` of the image from every border (None: the
    # loose box framing of `dome_cameras`).
    framing_margin: float | None = 0.02
    camera_distance: tuple[float, float] = (4.5, 5.5)
    ring_elevations: tuple[float, ...] = (2.0, 14.0, 26.0)
    preview: bool = False
    marker_layouts: tuple[str, ...] = field(default=("coco17_feet",))

    @property
    def subject(self) -> int:
        return self.seed if self.subject_seed is None else self.subject_seed

    @property
    def cloth(self) -> int:
        """Seed of the hidden cloth state (fold phase, count, position): `cloth_seed`, else `seed`."""
        return self.seed if self.cloth_seed is None else self.cloth_seed

    def to_dict(self) -> dict:
        return {
            "cameras": self.cameras, "frames": self.frames, "resolution": self.resolution,
            "fps": self.fps, "motions": list(self.motions),
            "texture_resolution": self.texture_resolution,
            "atlas_resolution": self.atlas_resolution, "ssaa": self.ssaa,
            "distortion": self.distortion, "jpeg_quality": self.jpeg_quality,
            "seed": self.seed, "subject_seed": self.subject, "cloth_seed": self.cloth,
            "framing_margin": self.framing_margin, "camera_distance": list(self.camera_distance),
            "ring_elevations": list(self.ring_elevations),
            "marker_layouts": list(self.marker_layouts),
        }


def at_fps(config: SynthConfig, fps: float) -> SynthConfig:
    """`config` at `fps` frames per second over the same duration (frames rounded, ≥ 1)."""
    if not (fps > 0 and math.isfinite(fps)):
        raise ValueError(f"fps {fps} must be positive")
    return replace(config, fps=float(fps), frames=max(1, round(config.frames * fps / config.fps)))


FAST_SECONDS = 2.4
FAST_FPS = (10, 15, 25, 30, 60)
_FAST = SynthConfig(cameras=12, resolution=320, frames=round(FAST_SECONDS * 30), fps=30.0,
                    motions=FAST_MOTIONS)

PRESETS = {
    "demo": SynthConfig(),
    "test": SynthConfig(cameras=4, frames=6, resolution=128, texture_resolution=128,
                        atlas_resolution=128, motions=("walk",), framing_margin=None,
                        camera_distance=(2.6, 3.4), ring_elevations=(2.0, 22.0, 42.0)),
    "bench": SynthConfig(frames=24, motions=("jog", "wave")),
    **{f"fast{fps}": at_fps(_FAST, fps) for fps in FAST_FPS},
}


def preset(name: str, **overrides) -> SynthConfig:
    """The preset `name` with the non-None `overrides` applied (KeyError lists the names)."""
    if name not in PRESETS:
        raise KeyError(f"unknown preset '{name}'; choose from {', '.join(PRESETS)}")
    return replace(PRESETS[name], **{k: v for k, v in overrides.items() if v is not None})
