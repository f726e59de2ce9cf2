"""Numba kernel of the hull implicit function: project, sample silhouette distances, rank.

Fuses what `hull.per_view_distances` + `hull.visual_hull_sdf` do in numpy (the reference
the tests compare against), without materialising the [C, N] distance matrix.
"""

from __future__ import annotations

import numba
import numpy as np

from dynahuman_tools.camera import Camera

F32 = np.float32


def pack_cameras(cameras: list[Camera], complete: list[bool]) -> np.ndarray:
    """[C, 28] float64 rows: R (9), t (3), fx fy cx cy skew (5), dist k1..k6 (8), w, h, complete."""
    rows = []
    for c, whole in zip(cameras, complete):
        d = np.concatenate([c.dist, np.zeros(8 - c.dist.size)])
        intr = [c.fx, c.fy, c.cx, c.cy, c.K[0, 1]]
        rows.append(np.concatenate([c.R.ravel(), c.t, intr, d, [c.width, c.height, float(whole)]]))
    return np.asarray(rows, dtype=np.float64)


def stack_images(images: list[np.ndarray]) -> np.ndarray:
    """[C, Hmax, Wmax] float32 stack (views of different sizes are zero-padded)."""
    h = max(i.shape[0] for i in images)
    w = max(i.shape[1] for i in images)
    out = np.zeros((len(images), h, w), dtype=np.float32)
    for k, im in enumerate(images):
        out[k, : im.shape[0], : im.shape[1]] = im
    return out


@numba.njit(cache=True, inline="always")
def _project(cam, x, y, z):
    xc = cam[0] * x + cam[1] * y + cam[2] * z + cam[9]
    yc = cam[3] * x + cam[4] * y + cam[5] * z + cam[10]
    zc = cam[6] * x + cam[7] * y + cam[8] * z + cam[11]
    if zc <= 0:
        return -1e9, -1e9, zc
    a, b = xc / zc, yc / zc
    r2 = a * a + b * b
    k1, k2, p1, p2, k3, k4, k5, k6 = cam[17], cam[18], cam[19], cam[20], cam[21], cam[22], cam[23], cam[24]
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    ad = a * radial + 2 * p1 * a * b + p2 * (r2 + 2 * a * a)
    bd = b * radial + p1 * (r2 + 2 * b * b) + 2 * p2 * a * b
    return cam[12] * ad + cam[16] * bd + cam[14], cam[13] * bd + cam[15], zc


@numba.njit(cache=True, inline="always")
def _bilinear(img, u, v, w, h):
    u = min(max(u, 0.0), w - 1.0)
    v = min(max(v, 0.0), h - 1.0)
    u0 = min(int(u), w - 2) if w > 1 else 0
    v0 = min(int(v), h - 2) if h > 1 else 0
    fu, fv = u - u0, v - v0
    return ((1 - fv) * ((1 - fu) * img[v0, u0] + fu * img[v0, u0 + 1])
            + fv * ((1 - fu) * img[v0 + 1, u0] + fu * img[v0 + 1, u0 + 1]))


@numba.njit(cache=True, parallel=True)
def hull_values(points, cams, sdfs, max_misses, far):
    """[N, 3] float32 points → [N] float32 hull values (see `hull.visual_hull_sdf`)."""
    n = points.shape[0]
    out = np.empty(n, dtype=np.float32)
    keep = max_misses + 1
    for i in numba.prange(n):
        top = np.full(keep, -np.inf)
        seen = 0
        for k in range(cams.shape[0]):
            cam = cams[k]
            w, h = int(cam[25]), int(cam[26])
            complete = cam[27] > 0
            u, v, z = _project(cam, points[i, 0], points[i, 1], points[i, 2])
            off = z <= 0 or u < -0.5 or u > w - 0.5 or v < -0.5 or v > h - 0.5
            if off and not complete:
                continue
            seen += 1
            if z <= 0:
                d = far
            else:
                outside = max(max(-0.5 - u, u - (w - 0.5)), max(-0.5 - v, v - (h - 0.5)))
                d_px = _bilinear(sdfs[k], u, v, w, h) + max(outside, 0.0)
                d = d_px * z * 2.0 / (cam[12] + cam[13])
            if d > top[keep - 1]:
                j = keep - 1
                while j > 0 and top[j - 1] < d:
                    top[j] = top[j - 1]
                    j -= 1
                top[j] = d
        out[i] = top[min(max_misses, seen - 2)] if seen >= 2 else far
    return out
