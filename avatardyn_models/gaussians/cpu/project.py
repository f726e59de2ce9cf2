"""EWA projection of 3D Gaussians into one camera and its hand-written backward (numba).

Everything is float32 and every literal is a `np.float32` (numba promotes float32 ×
Python float to float64). Work is split into chunks of `_CHUNK` Gaussians over `prange`
so each chunk allocates its small scratch matrices once.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from ..reference import ALPHA_MIN, EPS2D, NEAR_PLANE

F0 = np.float32(0.0)
F1 = np.float32(1.0)
F2 = np.float32(2.0)
HALF = np.float32(0.5)
NEAR = np.float32(NEAR_PLANE)
LOWPASS = np.float32(EPS2D)
A_MIN = np.float32(ALPHA_MIN)
INV_A_MIN = np.float32(1.0 / ALPHA_MIN)
_CHUNK = 512


@njit(cache=True, inline="always")
def _rotation(q, R):
    """Normalize quaternion q (w, x, y, z) into R [3, 3]; returns |q| (0 → degenerate)."""
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if norm == F0:
        return norm
    w, x, y, z = q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm
    R[0, 0] = F1 - F2 * (y * y + z * z)
    R[0, 1] = F2 * (x * y - w * z)
    R[0, 2] = F2 * (x * z + w * y)
    R[1, 0] = F2 * (x * y + w * z)
    R[1, 1] = F1 - F2 * (x * x + z * z)
    R[1, 2] = F2 * (y * z - w * x)
    R[2, 0] = F2 * (x * z - w * y)
    R[2, 1] = F2 * (y * z + w * x)
    R[2, 2] = F1 - F2 * (x * x + y * y)
    return norm


@njit(cache=True, inline="always")
def _covariance_2d(p, R, s, W, intr, Sig, T, U):
    """Σ₂ (without the low-pass) of one Gaussian: fills Σ (world), T = J W, U = Σ Tᵀ.

    p: camera-frame centre; intr: fx, fy, cx, cy, x_lo, x_hi, y_lo, y_hi.
    Returns (A, B, C) = Σ₂[0,0], Σ₂[0,1], Σ₂[1,1] and the clamped (tx, ty).
    """
    fx, fy = intr[0], intr[1]
    z = p[2]
    tx = z * min(max(p[0] / z, intr[4]), intr[5])
    ty = z * min(max(p[1] / z, intr[6]), intr[7])
    for i in range(3):
        for j in range(3):
            Sig[i, j] = (R[i, 0] * R[j, 0] * s[0] * s[0] + R[i, 1] * R[j, 1] * s[1] * s[1]
                         + R[i, 2] * R[j, 2] * s[2] * s[2])
    j00, j02 = fx / z, -fx * tx / (z * z)
    j11, j12 = fy / z, -fy * ty / (z * z)
    for k in range(3):
        T[0, k] = j00 * W[0, k] + j02 * W[2, k]
        T[1, k] = j11 * W[1, k] + j12 * W[2, k]
    for k in range(3):
        for r in range(2):
            U[k, r] = Sig[k, 0] * T[r, 0] + Sig[k, 1] * T[r, 1] + Sig[k, 2] * T[r, 2]
    A = T[0, 0] * U[0, 0] + T[0, 1] * U[1, 0] + T[0, 2] * U[2, 0]
    B = T[0, 0] * U[0, 1] + T[0, 1] * U[1, 1] + T[0, 2] * U[2, 1]
    C = T[1, 0] * U[0, 1] + T[1, 1] * U[1, 1] + T[1, 2] * U[2, 1]
    return A, B, C, tx, ty


@njit(cache=True, inline="always")
def _camera_point(m, W, t, p):
    for r in range(3):
        p[r] = W[r, 0] * m[0] + W[r, 1] * m[1] + W[r, 2] * m[2] + t[r]


@njit(cache=True, parallel=True)
def project_forward(means, quats, scales, opacities, W, t, intr, width, height,
                    xy, conic, depth, extent, rect):
    """Project N Gaussians; fills xy [N,2], conic [N,3], depth [N], extent [N,3], rect [N,4].

    extent: half-sizes (rx, ry) of the box where α can reach 1/255, i.e. the ellipse
    dᵀΣ₂⁻¹d ≤ level = 2 ln(255·o), and that level; rect: its inclusive pixel box (c0, c1, r0, r1) clipped to the image,
    c0 > c1 for a culled Gaussian (behind the near plane, too faint, or off-screen).
    """
    n = means.shape[0]
    for chunk in prange((n + _CHUNK - 1) // _CHUNK):
        R = np.empty((3, 3), np.float32)
        Sig = np.empty((3, 3), np.float32)
        T = np.empty((2, 3), np.float32)
        U = np.empty((3, 2), np.float32)
        p = np.empty(3, np.float32)
        for i in range(chunk * _CHUNK, min(n, (chunk + 1) * _CHUNK)):
            rect[i, 0], rect[i, 1], rect[i, 2], rect[i, 3] = 0, -1, 0, -1
            _camera_point(means[i], W, t, p)
            depth[i] = p[2]
            o = opacities[i]
            if p[2] < NEAR or not (o >= A_MIN):
                continue
            if _rotation(quats[i], R) == F0:
                continue
            A, B, C, _, _ = _covariance_2d(p, R, scales[i], W, intr, Sig, T, U)
            A += LOWPASS
            C += LOWPASS
            det = A * C - B * B
            if not (det > F0):
                continue
            u = intr[0] * p[0] / p[2] + intr[2]
            v = intr[1] * p[1] / p[2] + intr[3]
            level = F2 * math.log(min(o, F1) * INV_A_MIN)
            rx, ry = math.sqrt(level * A), math.sqrt(level * C)
            c0, c1 = max(0, math.floor(u - rx)), min(width - 1, math.ceil(u + rx))
            r0, r1 = max(0, math.floor(v - ry)), min(height - 1, math.ceil(v + ry))
            if c0 > c1 or r0 > r1:
                continue
            xy[i, 0], xy[i, 1] = u, v
            conic[i, 0], conic[i, 1], conic[i, 2] = C / det, -B / det, A / det
            extent[i, 0], extent[i, 1], extent[i, 2] = rx, ry, level
            rect[i, 0], rect[i, 1], rect[i, 2], rect[i, 3] = c0, c1, r0, r1


@njit(cache=True, parallel=True)
def project_backward(means, quats, scales, W, t, intr, rect, g_xy, g_conic, g_depth,
                     g_means, g_quats, g_scales):
    """Chain gradients of (xy, conic, depth) to means, quats and scales (overwrites them).

    With Q = Σ₂⁻¹ and dL = tr(G_Q dQ): G_Σ₂ = −Q G_Q Q; Σ₂ = T Σ Tᵀ gives G_Σ = Tᵀ G_Σ₂ T
    and G_T = 2 G_Σ₂ T Σ; T = J W gives G_J = G_T Wᵀ; Σ = M Mᵀ with M = R S gives
    G_M = 2 G_Σ M, then scales and the rotation; the quaternion's normalization last.
    """
    n = means.shape[0]
    fx, fy = intr[0], intr[1]
    for chunk in prange((n + _CHUNK - 1) // _CHUNK):
        R = np.empty((3, 3), np.float32)
        Sig = np.empty((3, 3), np.float32)
        T = np.empty((2, 3), np.float32)
        U = np.empty((3, 2), np.float32)
        GT = np.empty((2, 3), np.float32)
        GS = np.empty((3, 3), np.float32)
        GM = np.empty((3, 3), np.float32)
        p = np.empty(3, np.float32)
        for i in range(chunk * _CHUNK, min(n, (chunk + 1) * _CHUNK)):
            for k in range(3):
                g_means[i, k] = F0
                g_scales[i, k] = F0
                g_quats[i, k] = F0
            g_quats[i, 3] = F0
            if rect[i, 0] > rect[i, 1]:
                continue
            _camera_point(means[i], W, t, p)
            q = quats[i]
            qnorm = _rotation(q, R)
            s = scales[i]
            A, B, C, tx, ty = _covariance_2d(p, R, s, W, intr, Sig, T, U)
            A += LOWPASS
            C += LOWPASS
            det = A * C - B * B
            a, b, c = C / det, -B / det, A / det
            ga, gb, gc = g_conic[i, 0], HALF * g_conic[i, 1], g_conic[i, 2]
            # G2 = -Q GQ Q, Q = [[a, b], [b, c]], GQ = [[ga, gb], [gb, gc]] (symmetric)
            qa0, qa1 = a * ga + b * gb, a * gb + b * gc
            qb0, qb1 = b * ga + c * gb, b * gb + c * gc
            G00 = -(qa0 * a + qa1 * b)
            G01 = -(qa0 * b + qa1 * c)
            G11 = -(qb0 * b + qb1 * c)
            for k in range(3):
                GT[0, k] = F2 * (G00 * U[k, 0] + G01 * U[k, 1])
                GT[1, k] = F2 * (G01 * U[k, 0] + G11 * U[k, 1])
            for j in range(3):
                for k in range(3):
                    GS[j, k] = (T[0, j] * (G00 * T[0, k] + G01 * T[1, k])
                                + T[1, j] * (G01 * T[0, k] + G11 * T[1, k]))
            gj00 = GT[0, 0] * W[0, 0] + GT[0, 1] * W[0, 1] + GT[0, 2] * W[0, 2]
            gj02 = GT[0, 0] * W[2, 0] + GT[0, 1] * W[2, 1] + GT[0, 2] * W[2, 2]
            gj11 = GT[1, 0] * W[1, 0] + GT[1, 1] * W[1, 1] + GT[1, 2] * W[1, 2]
            gj12 = GT[1, 0] * W[2, 0] + GT[1, 1] * W[2, 1] + GT[1, 2] * W[2, 2]
            x, y, z = p[0], p[1], p[2]
            iz = F1 / z
            iz2 = iz * iz
            gu, gv = g_xy[i, 0], g_xy[i, 1]
            gx = gu * fx * iz
            gy = gv * fy * iz
            gz = (-gu * fx * x - gv * fy * y) * iz2 + g_depth[i]
            gz += -gj00 * fx * iz2 - gj11 * fy * iz2
            gz += F2 * (gj02 * fx * tx + gj12 * fy * ty) * iz2 * iz
            gtx, gty = -gj02 * fx * iz2, -gj12 * fy * iz2
            if intr[4] <= x / z <= intr[5]:
                gx += gtx
            else:
                gz += gtx * tx * iz
            if intr[6] <= y / z <= intr[7]:
                gy += gty
            else:
                gz += gty * ty * iz
            for k in range(3):
                g_means[i, k] = W[0, k] * gx + W[1, k] * gy + W[2, k] * gz
            for r in range(3):
                for j in range(3):
                    GM[r, j] = F2 * s[j] * (GS[r, 0] * R[0, j] + GS[r, 1] * R[1, j]
                                            + GS[r, 2] * R[2, j])
            for j in range(3):
                g_scales[i, j] = GM[0, j] * R[0, j] + GM[1, j] * R[1, j] + GM[2, j] * R[2, j]
                for r in range(3):
                    GM[r, j] *= s[j]  # now G_R
            _quat_backward(q, qnorm, GM, g_quats[i])


@njit(cache=True, inline="always")
def _quat_backward(q, qnorm, G, out):
    """G = dL/dR [3, 3] → dL/dq through R(q / |q|), written to out [4]."""
    w, x, y, z = q[0] / qnorm, q[1] / qnorm, q[2] / qnorm, q[3] / qnorm
    gw = F2 * (-z * G[0, 1] + y * G[0, 2] + z * G[1, 0] - x * G[1, 2] - y * G[2, 0]
               + x * G[2, 1])
    gx = F2 * (y * G[0, 1] + z * G[0, 2] + y * G[1, 0] - F2 * x * G[1, 1] - w * G[1, 2]
               + z * G[2, 0] + w * G[2, 1] - F2 * x * G[2, 2])
    gy = F2 * (-F2 * y * G[0, 0] + x * G[0, 1] + w * G[0, 2] + x * G[1, 0] + z * G[1, 2]
               - w * G[2, 0] + z * G[2, 1] - F2 * y * G[2, 2])
    gz = F2 * (-F2 * z * G[0, 0] - w * G[0, 1] + x * G[0, 2] + w * G[1, 0]
               - F2 * z * G[1, 1] + y * G[1, 2] + x * G[2, 0] + y * G[2, 1])
    dot = w * gw + x * gx + y * gy + z * gz
    out[0] = (gw - w * dot) / qnorm
    out[1] = (gx - x * dot) / qnorm
    out[2] = (gy - y * dot) / qnorm
    out[3] = (gz - z * dot) / qnorm
