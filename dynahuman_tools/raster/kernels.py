"""Numba kernels of the z-buffer rasterizer: projection, coverage + depth test, resolve.

Coverage uses float32 edge functions. Each edge is evaluated from its lower-indexed
vertex towards its higher-indexed one, so the two triangles sharing an edge compute
exactly negated values: a pixel centre on a shared edge belongs to exactly one of
them (top-left rule) and a closed mesh leaves no cracks. Barycentrics and depth of
the winning triangle are then recomputed once per covered pixel in float64.
"""

import numpy as np
from numba import njit, prange

_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
# Smallest normal float32: `e >= _TINY` is `e > 0` for any edge value of real geometry,
# and unlike a denormal it survives flush-to-zero modes set by other libraries.
_TINY = np.finfo(np.float32).tiny
_SPAN_MARGIN = np.float32(0.01)
_SPAN_REL = np.float32(1e-5)


@njit(cache=True, fastmath=False)
def _project(verts, K, R, t, near, screen32, screen64):
    """World [V, 3] → screen (u, v, 1/z) in float32 and float64; 1/z = -1 marks z < near."""
    fx, skew, cx = K[0, 0], K[0, 1], K[0, 2]
    fy, cy = K[1, 1], K[1, 2]
    for i in range(verts.shape[0]):
        x, y, z = verts[i, 0], verts[i, 1], verts[i, 2]
        xc = R[0, 0] * x + R[0, 1] * y + R[0, 2] * z + t[0]
        yc = R[1, 0] * x + R[1, 1] * y + R[1, 2] * z + t[1]
        zc = R[2, 0] * x + R[2, 1] * y + R[2, 2] * z + t[2]
        if zc < near:
            u, v, iz = 0.0, 0.0, -1.0
        else:
            iz = 1.0 / zc
            u = fx * xc * iz + skew * yc * iz + cx
            v = fy * yc * iz + cy
        screen64[i, 0], screen64[i, 1], screen64[i, 2] = u, v, iz
        screen32[i, 0], screen32[i, 1], screen32[i, 2] = u, v, iz


@njit(cache=True, fastmath=False)
def _edge(screen, ia, ib, orient):
    """Canonical edge a→b: (origin x, origin y, dx, dy), signed so the interior is positive."""
    if ia < ib:
        lo, hi, sign = ia, ib, orient
    else:
        lo, hi, sign = ib, ia, -orient
    ox, oy = screen[lo, 0], screen[lo, 1]
    return ox, oy, sign * (screen[hi, 0] - ox), sign * (screen[hi, 1] - oy)


@njit(cache=True, fastmath=False)
def _tie_threshold(dx, dy):
    """Smallest edge value that counts as inside: 0 for top-left edges, else just above 0.

    Interior-positive edges in y-down pixels: "left" edges run upwards (dy < 0), "top"
    edges are horizontal running right. A reversed edge is neither, so a centre exactly
    on an edge shared by two faces goes to exactly one of them.
    """
    return _F0 if dy < _F0 or (dy == _F0 and dx > _F0) else _TINY


@njit(cache=True, fastmath=False)
def _reciprocal(d):
    return _F1 / d if d != _F0 else _F0


@njit(cache=True, fastmath=False)
def _clip_span(lo, hi, r, dy, ox, inv_dy, thr):
    """Narrow a row's pixel range [lo, hi] to where edge value r − dy·(x − ox) ≥ thr.

    The crossing is widened by more than its float32 error (≈1e-7 of its distance to
    the edge origin), so the exact per-pixel test still decides every pixel near it;
    a shared edge yields the identical crossing in both faces, keeping ties exact.
    """
    if dy == _F0:
        return (lo, hi) if r >= thr else (_F1, _F0)
    d = r * inv_dy
    x = ox + d
    margin = _SPAN_MARGIN + _SPAN_REL * abs(d)
    if dy > _F0:
        return lo, min(hi, x + margin)
    return max(lo, x - margin), hi


@njit(cache=True, fastmath=False)
def _zbuffer(screen, faces, cull, ids, zbuf):
    """Nearest triangle per pixel centre: ids [H, W] (−1 = none), zbuf [H, W] of 1/z (0 = none)."""
    H, W = ids.shape
    for f in range(faces.shape[0]):
        i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
        iz0, iz1, iz2 = screen[i0, 2], screen[i1, 2], screen[i2, 2]
        if iz0 < _F0 or iz1 < _F0 or iz2 < _F0:
            continue
        x0, y0 = screen[i0, 0], screen[i0, 1]
        x1, y1 = screen[i1, 0], screen[i1, 1]
        x2, y2 = screen[i2, 0], screen[i2, 1]
        xlo, xhi = max(min(x0, x1, x2), _F0), min(max(x0, x1, x2), np.float32(W - 1))
        ylo, yhi = max(min(y0, y1, y2), _F0), min(max(y0, y1, y2), np.float32(H - 1))
        if xlo > xhi or ylo > yhi:
            continue
        xmin, xmax = int(np.ceil(xlo)), int(np.floor(xhi))
        ymin, ymax = int(np.ceil(ylo)), int(np.floor(yhi))
        if xmin > xmax or ymin > ymax:  # most faces of a dense mesh hold no pixel centre
            continue
        area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
        # area > 0 is clockwise on screen (y down): a back face of an outward mesh.
        if area == _F0 or (cull and area > _F0):
            continue
        orient = _F1 if area > _F0 else -_F1
        # Edge k is opposite vertex k, so its function is |area| × screen barycentric k.
        ax, ay, adx, ady = _edge(screen, i1, i2, orient)
        bx, by, bdx, bdy = _edge(screen, i2, i0, orient)
        cx, cy, cdx, cdy = _edge(screen, i0, i1, orient)
        at, bt, ct = _tie_threshold(adx, ady), _tie_threshold(bdx, bdy), _tie_threshold(cdx, cdy)
        inv_area = _F1 / abs(area)
        g1, g2 = (iz1 - iz0) * inv_area, (iz2 - iz0) * inv_area
        ria, rib, ric = _reciprocal(ady), _reciprocal(bdy), _reciprocal(cdy)
        for py in range(ymin, ymax + 1):
            fy = np.float32(py)
            ra, rb, rc = adx * (fy - ay), bdx * (fy - by), cdx * (fy - cy)
            lo, hi = np.float32(xmin), np.float32(xmax)
            lo, hi = _clip_span(lo, hi, ra, ady, ax, ria, at)
            lo, hi = _clip_span(lo, hi, rb, bdy, bx, rib, bt)
            lo, hi = _clip_span(lo, hi, rc, cdy, cx, ric, ct)
            if lo > hi:
                continue
            for px in range(int(np.ceil(lo)), int(np.floor(hi)) + 1):
                fx = np.float32(px)
                ea = ra - ady * (fx - ax)
                eb = rb - bdy * (fx - bx)
                ec = rc - cdy * (fx - cx)
                if (ea >= at) & (eb >= bt) & (ec >= ct):
                    iz = iz0 + eb * g1 + ec * g2
                    if iz > zbuf[py, px]:
                        zbuf[py, px] = iz
                        ids[py, px] = f


@njit(cache=True, fastmath=False)
def _resolve(screen, faces, ids, depth, bary):
    """Perspective-correct barycentrics [H, W, 3] and camera z [H, W] of each pixel's triangle."""
    H, W = ids.shape
    for py in range(H):
        for px in range(W):
            f = ids[py, px]
            if f < 0:
                depth[py, px] = np.inf
                bary[py, px, 0] = bary[py, px, 1] = bary[py, px, 2] = _F0
                continue
            i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
            x0, y0 = screen[i0, 0], screen[i0, 1]
            e1x, e1y = screen[i1, 0] - x0, screen[i1, 1] - y0
            e2x, e2y = screen[i2, 0] - x0, screen[i2, 1] - y0
            dx, dy = px - x0, py - y0
            inv_area = 1.0 / (e1x * e2y - e1y * e2x)
            l1 = (dx * e2y - dy * e2x) * inv_area
            l2 = (e1x * dy - e1y * dx) * inv_area
            w0 = (1.0 - l1 - l2) * screen[i0, 2]
            w1 = l1 * screen[i1, 2]
            w2 = l2 * screen[i2, 2]
            iz = w0 + w1 + w2
            depth[py, px] = 1.0 / iz
            bary[py, px, 0] = w0 / iz
            bary[py, px, 1] = w1 / iz
            bary[py, px, 2] = w2 / iz


@njit(cache=True, parallel=True, fastmath=False)
def rasterize_views(verts, faces, K, R, T, near, cull, ids, depth, bary):
    """Rasterize B views in parallel (one thread per view).

    verts [1|B, V, 3] f64 world, faces [F, 3] i32, K/R [B, 3, 3] f64, T [B, 3] f64.
    Overwrites ids [B, H, W] i32, depth [B, H, W] f32 and bary [B, H, W, 3] f32.
    """
    B = ids.shape[0]
    V = verts.shape[1]
    for b in prange(B):
        vb = min(np.int64(b), verts.shape[0] - 1)
        screen32 = np.empty((V, 3), np.float32)
        screen64 = np.empty((V, 3), np.float64)
        _project(verts[vb], K[b], R[b], T[b], near, screen32, screen64)
        ids[b].fill(-1)
        depth[b].fill(_F0)
        _zbuffer(screen32, faces, cull, ids[b], depth[b])
        _resolve(screen64, faces, ids[b], depth[b], bary[b])


@njit(cache=True, parallel=True, fastmath=False)
def interpolate_views(ids, bary, faces, attrs, out):
    """out[b, y, x] = Σ_k bary[b, y, x, k] · attrs[vb, faces[id, k]] on covered pixels."""
    B, H, W = ids.shape
    C = attrs.shape[2]
    for b in prange(B):
        vb = min(np.int64(b), attrs.shape[0] - 1)
        for py in range(H):
            for px in range(W):
                f = ids[b, py, px]
                if f < 0:
                    continue
                for k in range(3):
                    w = bary[b, py, px, k]
                    v = faces[f, k]
                    for c in range(C):
                        out[b, py, px, c] += w * attrs[vb, v, c]
