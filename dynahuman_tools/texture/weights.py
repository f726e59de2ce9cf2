"""How much each photo pixel is trusted: viewing angle and distance to the silhouette edge.

Near a silhouette or an occlusion edge a small misalignment of the body mesh makes a
pixel show the background or the occluding part instead of the surface the mesh puts
there, so pixels within `edge_px` of such an edge are down-weighted linearly (0 on the
edge). Edges are where the mesh covers a pixel the person mask does not, where the mesh
ends, and where the depth jumps by more than `depth_edge` between neighbouring pixels.
Grazing views smear one pixel over many texels: `views.gather_samples` multiplies this
by the angle weight cos(θ)^p (zero below `min_cos`).
"""

from __future__ import annotations

import cv2
import numpy as np
from numba import njit, prange


@njit(cache=True, parallel=True)
def _interior(tri_id, depth, person, depth_edge, out):
    """out[b, i, j] = 1 where the pixel is covered, in the person mask and not on a depth
    jump; 0 elsewhere (the zeros are the edges the distance is measured to)."""
    B, H, W = tri_id.shape
    for b in prange(B):
        for i in range(H):
            for j in range(W):
                if tri_id[b, i, j] < 0 or not person[b, i, j]:
                    out[b, i, j] = 0
                    continue
                d = depth[b, i, j]
                jump = False
                if i > 0 and abs(depth[b, i - 1, j] - d) > depth_edge:
                    jump = True
                elif i < H - 1 and abs(depth[b, i + 1, j] - d) > depth_edge:
                    jump = True
                elif j > 0 and abs(depth[b, i, j - 1] - d) > depth_edge:
                    jump = True
                elif j < W - 1 and abs(depth[b, i, j + 1] - d) > depth_edge:
                    jump = True
                out[b, i, j] = 0 if jump else 1


def edge_weights(
    tri_id: np.ndarray, depth: np.ndarray, person: np.ndarray, *, edge_px: float, depth_edge: float
) -> np.ndarray:
    """[B, H, W] float32 weight in [0, 1]: 0 off the person, ramping to 1 at `edge_px`
    pixels from the nearest silhouette / mask / depth edge.

    tri_id, depth: the rasterizer's fragments; person: [B, H, W] bool person masks.
    Background depth is +inf, so a covered pixel next to the background is a depth jump too.
    """
    interior = np.empty(tri_id.shape, np.uint8)
    _interior(tri_id, depth, np.ascontiguousarray(person), np.float32(depth_edge), interior)
    out = np.zeros(tri_id.shape, np.float32)
    H, W = tri_id.shape[1:]
    for b in range(tri_id.shape[0]):
        rows = np.flatnonzero(interior[b].any(1))
        cols = np.flatnonzero(interior[b].any(0))
        if rows.size == 0:
            continue
        # The person's bounding box plus a ring of zeros (or the image border) gives the
        # same distances as the whole image, at a fraction of the cost.
        r0, r1 = max(rows[0] - 1, 0), min(rows[-1] + 2, H)
        c0, c1 = max(cols[0] - 1, 0), min(cols[-1] + 2, W)
        crop = interior[b, r0:r1, c0:c1]
        if edge_px > 0:
            # Distance (px) from each interior pixel to the nearest zero: 1 next to an edge.
            dist = cv2.distanceTransform(crop, cv2.DIST_L2, 3)
            out[b, r0:r1, c0:c1] = np.minimum(dist * np.float32(1.0 / edge_px), 1.0)
        else:
            out[b, r0:r1, c0:c1] = crop
    return out
