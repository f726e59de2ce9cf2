"""Smooth fill of texels no photo saw (soles, underarms), inside the valid texel mask.

Push-pull: average the known texels down a pyramid (each level halves the resolution,
weights are counts clipped to 1), then fill each level's unknown texels from the
bilinearly upsampled coarser level. Known texels keep their values exactly; a hole
takes a smooth blend of the known texels around it in UV space (which near a chart
border may include a neighbouring chart, hence the valid mask keeps the result on the
charts only).
"""

from __future__ import annotations

import cv2
import numpy as np


def push_pull(image: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Fill the unknown texels of an [R, R, C] image from the known ones ([R, R] bool).

    Returns a float32 copy; if nothing is known the image stays zero.
    """
    color = np.where(known[..., None], image, 0.0).astype(np.float32)
    weight = known.astype(np.float32)
    return _fill(color, weight)


def _fill(color: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Recursive push-pull on premultiplied colour `color` and coverage `weight` ∈ [0, 1]."""
    h, w = weight.shape
    if h <= 1 or w <= 1 or weight.min() >= 1.0:
        total = weight.sum()
        mean = color.reshape(-1, color.shape[-1]).sum(0) / total if total > 0 else 0.0
        return np.where(weight[..., None] > 0, color / np.maximum(weight, 1e-12)[..., None], mean)
    # Pad to even size, then sum 2×2 blocks (push).
    ph, pw = h % 2, w % 2
    c = np.pad(color, ((0, ph), (0, pw), (0, 0)))
    wt = np.pad(weight, ((0, ph), (0, pw)))
    c_small = c.reshape(c.shape[0] // 2, 2, c.shape[1] // 2, 2, -1).sum((1, 3))
    w_small = wt.reshape(wt.shape[0] // 2, 2, wt.shape[1] // 2, 2).sum((1, 3))
    scale = np.where(w_small > 1.0, 1.0 / np.maximum(w_small, 1e-12), 1.0)
    coarse = _fill(c_small * scale[..., None], np.minimum(w_small, 1.0))
    # Pull: upsample the filled coarse level and blend it under the partial coverage.
    up = cv2.resize(coarse, (c.shape[1], c.shape[0]), interpolation=cv2.INTER_LINEAR)
    up = up.reshape(c.shape)[:h, :w]
    own = color / np.maximum(weight, 1e-12)[..., None]
    alpha = weight[..., None]
    return (alpha * own + (1.0 - alpha) * up).astype(np.float32)


def fill_unobserved(texture: np.ndarray, observed: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """[R, R, C] texture with unobserved valid texels filled and invalid texels zero."""
    filled = push_pull(texture, observed & valid)
    return np.where(valid[..., None], filled, 0.0).astype(np.float32)
