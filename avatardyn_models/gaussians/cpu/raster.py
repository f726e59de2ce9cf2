"""Tile binning and front-to-back compositing of projected Gaussians, forward and backward.

One global stable depth sort (radix on the float32 bits), then 16×16 tile lists filled
in that order, so no per-tile sort. Inside a tile the loop runs over the tile's
Gaussians in depth order and visits, row by row, only the pixels inside the ellipse
where α can reach 1/255, with the tile's transmittance/colour buffers local to the
thread. The backward replays the same order and writes one gradient slot per
(tile, Gaussian) entry, summed per Gaussian afterwards — no atomics.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ..reference import ALPHA_MAX, T_MIN
from .project import A_MIN, F0, F1, HALF

TILE = 16
A_MAX = np.float32(ALPHA_MAX)
TRANS_MIN = np.float32(T_MIN)
_RADIX_BITS = 11


@njit(cache=True)
def depth_order(depth, rect):
    """Indices of the visible Gaussians (rect not empty), stably sorted by depth.

    LSD radix sort on the float32 bit patterns, which order like the values for the
    positive depths that survive the near plane; ties keep the index order.
    """
    n = depth.shape[0]
    visible = 0
    for i in range(n):
        if rect[i, 0] <= rect[i, 1]:
            visible += 1
    idx = np.empty(visible, np.int32)
    keys = np.empty(visible, np.uint32)
    bits = depth.view(np.uint32)
    j = 0
    for i in range(n):
        if rect[i, 0] <= rect[i, 1]:
            idx[j] = i
            keys[j] = bits[i]
            j += 1
    idx_tmp = np.empty_like(idx)
    keys_tmp = np.empty_like(keys)
    buckets = 1 << _RADIX_BITS
    mask = np.uint32(buckets - 1)
    for shift in range(0, 32, _RADIX_BITS):
        count = np.zeros(buckets + 1, np.int64)
        for i in range(visible):
            count[((keys[i] >> np.uint32(shift)) & mask) + 1] += 1
        for b in range(buckets):
            count[b + 1] += count[b]
        for i in range(visible):
            d = (keys[i] >> np.uint32(shift)) & mask
            pos = count[d]
            count[d] += 1
            keys_tmp[pos] = keys[i]
            idx_tmp[pos] = idx[i]
        idx, idx_tmp = idx_tmp, idx
        keys, keys_tmp = keys_tmp, keys
    return idx


@njit(cache=True)
def bin_tiles(order, rect, tiles_x, tiles_y):
    """Tile lists in depth order: (offsets [tiles + 1], gaussian ids [entries])."""
    counts = np.zeros(tiles_x * tiles_y + 1, np.int64)
    for g in order:
        for ty in range(rect[g, 2] // TILE, rect[g, 3] // TILE + 1):
            for tx in range(rect[g, 0] // TILE, rect[g, 1] // TILE + 1):
                counts[ty * tiles_x + tx + 1] += 1
    for i in range(tiles_x * tiles_y):
        counts[i + 1] += counts[i]
    fill = counts[:-1].copy()
    ids = np.empty(counts[-1], np.int32)
    for g in order:
        for ty in range(rect[g, 2] // TILE, rect[g, 3] // TILE + 1):
            for tx in range(rect[g, 0] // TILE, rect[g, 1] // TILE + 1):
                t = ty * tiles_x + tx
                ids[fill[t]] = g
                fill[t] += 1
    return counts, ids


@njit(cache=True, inline="always")
def _row_span(row, u, v, a, b, c, level, x0, x1):
    """Columns [lo, hi] of `row` inside the ellipse a dx² + 2b dx dy + c dy² ≤ level,
    clipped to the tile's [x0, x1]. Float rounding can only drop a pixel whose α is
    within float32 precision of 1/255."""
    dy = np.float32(row) - v
    disc = b * b * dy * dy - a * (c * dy * dy - level)
    if disc < F0:
        return 1, 0
    sq = math.sqrt(disc)
    lo = max(x0, math.ceil(u + (-b * dy - sq) / a))
    hi = min(x1, math.floor(u + (-b * dy + sq) / a))
    return lo, hi


@njit(cache=True, parallel=True)
def raster_forward(tile_order, offsets, ids, xy, conic, opacities, extent, feats, width,
                   height, tiles_x, out_feat, out_trans, out_last):
    """Composite feats [N, 4] (RGB + depth) into out_feat [H, W, 4]; final transmittance
    out_trans [H, W]; out_last [H, W] = entry index of each pixel's last contribution
    (−1: none). The four channels are spelled out: a runtime-length channel loop in the
    innermost pixel loop costs a third of the time."""
    for i in prange(tile_order.shape[0]):
        tile = tile_order[i]
        x0, y0 = (tile % tiles_x) * TILE, (tile // tiles_x) * TILE
        x1, y1 = min(x0 + TILE, width) - 1, min(y0 + TILE, height) - 1
        # a finished pixel keeps its transmittance negated, so one load tells both
        trans = np.ones(TILE * TILE, np.float32)
        acc = np.zeros((TILE * TILE, 4), np.float32)
        last = np.full(TILE * TILE, -1, np.int32)
        remaining = (x1 - x0 + 1) * (y1 - y0 + 1)
        for k in range(offsets[tile], offsets[tile + 1]):
            if remaining == 0:
                break
            g = ids[k]
            u, v = xy[g, 0], xy[g, 1]
            a, b, c = conic[g, 0], conic[g, 1], conic[g, 2]
            o = opacities[g]
            f0, f1, f2, f3 = feats[g, 0], feats[g, 1], feats[g, 2], feats[g, 3]
            level = extent[g, 2]
            r0 = max(y0, math.ceil(v - extent[g, 1]))
            r1 = min(y1, math.floor(v + extent[g, 1]))
            for row in range(r0, r1 + 1):
                lo, hi = _row_span(row, u, v, a, b, c, level, x0, x1)
                dy = np.float32(row) - v
                for col in range(lo, hi + 1):
                    p = (row - y0) * TILE + (col - x0)
                    t_p = trans[p]
                    if t_p < F0:
                        continue
                    dx = np.float32(col) - u
                    sigma = HALF * (a * dx * dx + c * dy * dy) + b * dx * dy
                    alpha = min(A_MAX, o * math.exp(-sigma))
                    if alpha < A_MIN:
                        continue
                    t_next = t_p * (F1 - alpha)
                    if t_next < TRANS_MIN:
                        trans[p] = -t_p
                        remaining -= 1
                        continue
                    w = alpha * t_p
                    acc[p, 0] += w * f0
                    acc[p, 1] += w * f1
                    acc[p, 2] += w * f2
                    acc[p, 3] += w * f3
                    trans[p] = t_next
                    last[p] = k
        for row in range(y0, y1 + 1):
            for col in range(x0, x1 + 1):
                p = (row - y0) * TILE + (col - x0)
                out_trans[row, col] = abs(trans[p])
                out_last[row, col] = last[p]
                for d in range(4):
                    out_feat[row, col, d] = acc[p, d]


@njit(cache=True, parallel=True)
def raster_backward(tile_order, offsets, ids, xy, conic, opacities, extent, feats, width,
                    height, tiles_x, out_feat, out_trans, out_last, g_feat, g_alpha,
                    e_xy, e_conic, e_opacity, e_feat):
    """Per-entry gradients (e_* [entries, …]) of the loss w.r.t. each entry's Gaussian
    (2D mean, conic, opacity, features), given g_feat [H, W, 4] and g_alpha [H, W].

    For pixel weights wᵢ = αᵢ Tᵢ: ∂C/∂αᵢ = Tᵢ fᵢ − Sᵢ/(1 − αᵢ) with Sᵢ the colour
    composited behind i (final minus running), ∂alpha/∂αᵢ = T_final/(1 − αᵢ).
    """
    D = 4
    npix = TILE * TILE
    for i in prange(tile_order.shape[0]):
        tile = tile_order[i]
        x0, y0 = (tile % tiles_x) * TILE, (tile // tiles_x) * TILE
        x1, y1 = min(x0 + TILE, width) - 1, min(y0 + TILE, height) - 1
        # tile-local copies of the per-pixel inputs: contiguous, read once
        trans = np.ones(npix, np.float32)
        acc = np.zeros((npix, D), np.float32)
        final = np.zeros((npix, D), np.float32)
        grad = np.zeros((npix, D), np.float32)
        grad_a = np.zeros(npix, np.float32)
        last = np.full(npix, -1, np.int32)
        end = -1
        for row in range(y0, y1 + 1):
            for col in range(x0, x1 + 1):
                p = (row - y0) * TILE + (col - x0)
                last[p] = out_last[row, col]
                end = max(end, last[p])
                grad_a[p] = g_alpha[row, col] * out_trans[row, col]
                for d in range(D):
                    final[p, d] = out_feat[row, col, d]
                    grad[p, d] = g_feat[row, col, d]
        for k in range(offsets[tile], end + 1):
            g = ids[k]
            u, v = xy[g, 0], xy[g, 1]
            a, b, c = conic[g, 0], conic[g, 1], conic[g, 2]
            o = opacities[g]
            level = extent[g, 2]
            r0 = max(y0, math.ceil(v - extent[g, 1]))
            r1 = min(y1, math.floor(v + extent[g, 1]))
            f0, f1, f2, f3 = feats[g, 0], feats[g, 1], feats[g, 2], feats[g, 3]
            gu = gv = ga = gb = gc = gop = F0
            e0 = e1 = e2 = e3 = F0
            for row in range(r0, r1 + 1):
                lo, hi = _row_span(row, u, v, a, b, c, level, x0, x1)
                dy = np.float32(row) - v
                for col in range(lo, hi + 1):
                    p = (row - y0) * TILE + (col - x0)
                    if k > last[p]:
                        continue
                    dx = np.float32(col) - u
                    sigma = HALF * (a * dx * dx + c * dy * dy) + b * dx * dy
                    vis = math.exp(-sigma)
                    alpha = min(A_MAX, o * vis)
                    if alpha < A_MIN:
                        continue
                    t_i = trans[p]
                    w = alpha * t_i
                    inv = F1 / (F1 - alpha)
                    acc[p, 0] += w * f0
                    acc[p, 1] += w * f1
                    acc[p, 2] += w * f2
                    acc[p, 3] += w * f3
                    g0, g1, g2, g3 = grad[p, 0], grad[p, 1], grad[p, 2], grad[p, 3]
                    g_a = t_i * (g0 * f0 + g1 * f1 + g2 * f2 + g3 * f3) + inv * (
                        grad_a[p] - g0 * (final[p, 0] - acc[p, 0]) - g1 * (final[p, 1] - acc[p, 1])
                        - g2 * (final[p, 2] - acc[p, 2]) - g3 * (final[p, 3] - acc[p, 3]))
                    e0 += w * g0
                    e1 += w * g1
                    e2 += w * g2
                    e3 += w * g3
                    trans[p] = t_i * (F1 - alpha)
                    if o * vis <= A_MAX:
                        gop += g_a * vis
                        g_sigma = -g_a * o * vis
                        ga += g_sigma * HALF * dx * dx
                        gb += g_sigma * dx * dy
                        gc += g_sigma * HALF * dy * dy
                        gu -= g_sigma * (a * dx + b * dy)
                        gv -= g_sigma * (b * dx + c * dy)
            e_feat[k, 0], e_feat[k, 1], e_feat[k, 2], e_feat[k, 3] = e0, e1, e2, e3
            e_xy[k, 0], e_xy[k, 1] = gu, gv
            e_conic[k, 0], e_conic[k, 1], e_conic[k, 2] = ga, gb, gc
            e_opacity[k] = gop
        for k in range(max(offsets[tile], end + 1), offsets[tile + 1]):
            e_xy[k, 0] = e_xy[k, 1] = F0
            e_conic[k, 0] = e_conic[k, 1] = e_conic[k, 2] = F0
            e_opacity[k] = F0
            for d in range(D):
                e_feat[k, d] = F0


def interleaved_tiles(num_tiles: int, num_threads: int) -> np.ndarray:
    """Tile ids ordered so that the contiguous blocks a static `prange` schedule hands to
    each thread take every `num_threads`-th tile: busy and empty regions split evenly."""
    return np.argsort(np.arange(num_tiles) % max(1, num_threads), kind="stable").astype(np.int32)


@njit(cache=True)
def sum_entries(ids, e_xy, e_conic, e_opacity, e_feat, g_xy, g_conic, g_opacity, g_feat):
    """Add each entry's gradients to its Gaussian's (outputs zeroed by the caller)."""
    D = e_feat.shape[1]
    for k in range(ids.shape[0]):
        g = ids[k]
        g_xy[g, 0] += e_xy[k, 0]
        g_xy[g, 1] += e_xy[k, 1]
        g_conic[g, 0] += e_conic[k, 0]
        g_conic[g, 1] += e_conic[k, 1]
        g_conic[g, 2] += e_conic[k, 2]
        g_opacity[g] += e_opacity[k]
        for d in range(D):
            g_feat[g, d] += e_feat[k, d]
