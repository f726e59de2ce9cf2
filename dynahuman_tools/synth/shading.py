"""Fixed studio lighting (Lambert + ambient), colour encoding and the backdrop.

Colour pipeline: albedo is linear RGB; shaded radiance = albedo × lambert(n) × cavity
(`synth.wrinkles`: n the wrinkled surface's normal), linear, clipped to [0, 1]; images and
GT textures store its sRGB encoding (IEC 61966-2-1). The GT texture of a frame is
therefore the value an ideal texture embedding reads back from the (pre-JPEG) images.
"""

from __future__ import annotations

import cv2
import numpy as np

AMBIENT = 0.28
# World-frame (Z up) unit directions *towards* the lights and their intensities: a key
# light front-left above, a fill front-right, a rim light from behind.
LIGHTS = (
    (np.array([0.45, -0.75, 0.50]), 0.70),
    (np.array([-0.65, -0.55, 0.25]), 0.30),
    (np.array([0.10, 0.85, 0.55]), 0.25),
)
BACKDROP_SRGB = np.array([0.40, 0.50, 0.44])


def lambert(normals: np.ndarray) -> np.ndarray:
    """[..., 3] world unit normals → [...] shading factor: ambient + Σ Iᵢ max(0, n·lᵢ)."""
    out = np.full(normals.shape[:-1], AMBIENT, dtype=normals.dtype)
    for direction, intensity in LIGHTS:
        unit = (direction / np.linalg.norm(direction)).astype(normals.dtype)
        out += normals.dtype.type(intensity) * np.clip(normals @ unit, 0.0, None)
    return out


def normalize(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    c = np.clip(c, 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)


_SRGB8_LEVELS = 1 << 16
_SRGB8_TABLE = None


def encode_srgb8(linear: np.ndarray) -> np.ndarray:
    """Linear [0, 1] → uint8 sRGB through a 65,536-entry table (the same numbers as
    `to_uint8(linear_to_srgb(x))` to within one table step, ~10× faster on images)."""
    global _SRGB8_TABLE
    if _SRGB8_TABLE is None:
        _SRGB8_TABLE = to_uint8(linear_to_srgb(np.arange(_SRGB8_LEVELS) / (_SRGB8_LEVELS - 1)))
    index = np.rint(np.clip(linear, 0.0, 1.0) * np.float32(_SRGB8_LEVELS - 1)).astype(np.int32)
    return _SRGB8_TABLE[index]


def to_uint8(srgb: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(srgb * 255.0), 0, 255).astype(np.uint8)


def backdrop(height: int, width: int, rng: np.random.Generator) -> np.ndarray:
    """[H, W, 3] sRGB float backdrop: a muted green-grey with a soft vertical falloff and
    a faint smooth mottle (never a person colour)."""
    rows = np.linspace(0.0, 1.0, height)[:, None, None]
    coarse = rng.random((6, 6))
    mottle = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)[..., None]
    tone = 1.06 - 0.16 * rows + 0.05 * (mottle - 0.5)
    return np.clip(BACKDROP_SRGB[None, None] * tone, 0.0, 1.0)
