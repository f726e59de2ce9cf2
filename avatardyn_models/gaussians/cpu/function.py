"""The CPU backend: numba kernels per camera, wrapped in a `torch.autograd.Function`."""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import torch
from torch import Tensor

from ..reference import jacobian_limits
from . import project, raster


@dataclass
class _CameraState:
    """What one camera's forward keeps for its backward."""

    W: np.ndarray
    t: np.ndarray
    intr: np.ndarray
    xy: np.ndarray
    conic: np.ndarray
    extent: np.ndarray
    rect: np.ndarray
    feats: np.ndarray
    tile_order: np.ndarray
    offsets: np.ndarray
    ids: np.ndarray
    out_feat: np.ndarray
    out_trans: np.ndarray
    out_last: np.ndarray


def _f32(x: Tensor) -> np.ndarray:
    return np.ascontiguousarray(x.detach().to(torch.float32).numpy())


def _intrinsics(K: Tensor, width: int, height: int) -> np.ndarray:
    """fx, fy, cx, cy and the Jacobian clamp range, float32 [8]."""
    limits = [float(v) for v in jacobian_limits(K.double(), width, height)]
    values = [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), *limits]
    return np.array(values, np.float32)


def _forward_camera(means, quats, scales, opacities, colors, viewmat, K, width, height):
    n = means.shape[0]
    W, t = _f32(viewmat[:3, :3]), _f32(viewmat[:3, 3])
    intr = _intrinsics(K, width, height)
    xy = np.zeros((n, 2), np.float32)
    conic = np.zeros((n, 3), np.float32)
    depth = np.zeros(n, np.float32)
    extent = np.zeros((n, 3), np.float32)
    rect = np.zeros((n, 4), np.int32)
    project.project_forward(means, quats, scales, opacities, W, t, intr, width, height,
                            xy, conic, depth, extent, rect)
    order = raster.depth_order(depth, rect)
    tiles_x, tiles_y = -(-width // raster.TILE), -(-height // raster.TILE)
    offsets, ids = raster.bin_tiles(order, rect, tiles_x, tiles_y)
    feats = np.concatenate([colors, depth[:, None]], 1)
    out_feat = np.empty((height, width, feats.shape[1]), np.float32)
    out_trans = np.empty((height, width), np.float32)
    out_last = np.empty((height, width), np.int32)
    tile_order = raster.interleaved_tiles(tiles_x * tiles_y, numba.get_num_threads())
    raster.raster_forward(tile_order, offsets, ids, xy, conic, opacities, extent, feats, width, height,
                          tiles_x, out_feat, out_trans, out_last)
    return _CameraState(W, t, intr, xy, conic, extent, rect, feats, tile_order, offsets, ids,
                        out_feat, out_trans, out_last)


def _backward_camera(s: _CameraState, means, quats, scales, opacities, g_feat, g_alpha):
    n, D = s.feats.shape
    height, width = s.out_trans.shape
    m = s.ids.shape[0]
    e_xy, e_conic = np.empty((m, 2), np.float32), np.empty((m, 3), np.float32)
    e_opacity, e_feat = np.empty(m, np.float32), np.empty((m, D), np.float32)
    raster.raster_backward(s.tile_order, s.offsets, s.ids, s.xy, s.conic, opacities, s.extent, s.feats,
                           width, height, -(-width // raster.TILE),
                           s.out_feat, s.out_trans, s.out_last, g_feat, g_alpha,
                           e_xy, e_conic, e_opacity, e_feat)
    g_xy, g_conic = np.zeros((n, 2), np.float32), np.zeros((n, 3), np.float32)
    g_opacity, g_feats = np.zeros(n, np.float32), np.zeros((n, D), np.float32)
    raster.sum_entries(s.ids, e_xy, e_conic, e_opacity, e_feat, g_xy, g_conic, g_opacity,
                       g_feats)
    g_means, g_quats = np.empty((n, 3), np.float32), np.empty((n, 4), np.float32)
    g_scales = np.empty((n, 3), np.float32)
    project.project_backward(means, quats, scales, s.W, s.t, s.intr, s.rect, g_xy, g_conic,
                             np.ascontiguousarray(g_feats[:, -1]), g_means, g_quats, g_scales)
    return g_means, g_quats, g_scales, g_opacity, g_feats[:, :-1]


class RasterizeCPU(torch.autograd.Function):
    """(means, quats, scales, opacities, colors [B, N, C], viewmats, Ks) → rgb, depth, alpha."""

    @staticmethod
    def forward(ctx, means, quats, scales, opacities, colors, viewmats, Ks, width, height):
        if colors.shape[-1] != 3:
            raise ValueError(f"the cpu renderer composites RGB: colors [B, N, 3], got "
                             f"{tuple(colors.shape)}")
        arrays = [_f32(x) for x in (means, quats, scales, opacities)]
        states = [
            _forward_camera(*arrays, _f32(colors[b]), viewmats[b], Ks[b], width, height)
            for b in range(viewmats.shape[0])
        ]
        ctx.states, ctx.arrays = states, arrays
        ctx.dtypes = [x.dtype for x in (means, quats, scales, opacities, colors)]
        out = torch.from_numpy(np.stack([s.out_feat for s in states])).to(colors.dtype)
        alpha = torch.from_numpy(1.0 - np.stack([s.out_trans for s in states])[..., None])
        C = colors.shape[-1]
        return out[..., :C], out[..., C:], alpha.to(colors.dtype)

    @staticmethod
    def backward(ctx, g_rgb, g_depth, g_alpha):
        g_feat = torch.cat([g_rgb, g_depth], -1)
        totals = [np.zeros_like(a) for a in ctx.arrays]
        g_colors = []
        for b, state in enumerate(ctx.states):
            *grads, g_col = _backward_camera(state, *ctx.arrays, _f32(g_feat[b]),
                                             _f32(g_alpha[b, ..., 0]))
            for total, g in zip(totals, grads):
                total += g
            g_colors.append(g_col)
        out = [torch.from_numpy(g).to(dt) for g, dt in zip(totals, ctx.dtypes)]
        out.append(torch.from_numpy(np.stack(g_colors)).to(ctx.dtypes[-1]))
        return (*out, None, None, None, None)


def render_cpu(means: Tensor, quats: Tensor, scales: Tensor, opacities: Tensor, colors: Tensor,
               viewmats: Tensor, Ks: Tensor, width: int, height: int
               ) -> tuple[Tensor, Tensor, Tensor]:
    """Render B cameras with the numba kernels (float32 inside; CPU tensors only).

    colors: [B, N, 3]. Returns rgb [B, H, W, 3], depth [B, H, W, 1], alpha [B, H, W, 1].
    """
    return RasterizeCPU.apply(means, quats, scales, opacities, colors, viewmats, Ks,
                              width, height)
