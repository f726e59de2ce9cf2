"""sRGB ↔ linear light (IEC 61966-2-1). Photos and stored textures are sRGB; the solve
runs in linear light, because a camera pixel (and the renderer's bilinear albedo
lookup) blends radiance linearly: blending sRGB values of a high-contrast pattern
misses by up to ~0.07."""

from __future__ import annotations

import numpy as np


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB values in [0, 1] → linear light (same shape, float32)."""
    c = np.asarray(c, np.float32)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """Linear light in [0, 1] (clipped) → sRGB values (same shape, float32)."""
    c = np.clip(np.asarray(c, np.float32), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055).astype(np.float32)


def srgb8_to_linear_table() -> np.ndarray:
    """[256] float32: the linear value of each 8-bit sRGB code."""
    return srgb_to_linear(np.arange(256, dtype=np.float32) / 255.0)
