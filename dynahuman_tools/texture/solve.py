"""The texture that best explains the photos through bilinear sampling, held near the
texels' local averages: a regularised least-squares solve on banded normal equations.

Unknown: an R×R×3 texture T. Each photo sample n (texel coordinates ``x, y`` as in
`body.texel_map`: texel (i, j) has its centre at x=j, y=i; weight w; colour I) predicts
``bilinear(T, x, y)``, a blend of the 4 texels around it (indices clamped at the grid
border, like `grid_sample(padding_mode="border")`). We minimise

    Σ_n w_n ‖I_n − bilinear(T, x_n, y_n)‖² + Σ_k (μ·W_k + λ) ‖T_k − S_k‖²

where S is the splat (the bilinear-weighted average of the samples per texel) and
W_k = Σ_n w_n·bilinear_k(x_n, y_n) is texel k's sample weight. Each sample couples
texels at most one row/column apart, so AᵀWA is a 9-point stencil stored as
``[R, R, 9]`` (entry ``(dy+1)·3 + (dx+1)`` couples texel (y, x) with (y+dy, x+dx)).
Jacobi-preconditioned conjugate gradients start from the splat.

Why the prior scales with W_k (μ, "prior"). A texel is meant to hold the surface's mean
colour over its footprint (the GT textures are box filters, and Gaussians built on the
texel list read one texel each). The unregularised bilinear fit converges instead to the
L2 projection of the surface colour onto the bilinear hat functions, which over-shoots at
every sharp edge finer than a texel (on the demo capture's stripes and dots that
projection is 25 dB PSNR away from the box average), while the splat is a tent average,
one texel-width blurrier than the box. Mixing the two in proportion to each texel's own
evidence lands in between; with μ = 1 (the splat counts as much as the samples it
averages) the demo's texture is 37 dB from the GT on texels with ≥ 1 pixel's weight,
against 28 dB with a fixed λ = 0.15 (which let the most-observed texels, 26.7 dB, drift
furthest towards the projection: an absolute λ weakens as views are added). The system
stays well conditioned, so 4 steps converge. λ (absolute, small) only keeps unobserved
texels (W_k = 0) determined. μ = 0 is the plain damped fit (exact when the photos were
rendered from an R×R texture, as in the tests).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

STENCIL = 9
CENTER = 4


@dataclass
class Samples:
    """Photo samples of one frame in texture space.

    x, y: [N] float32 texel coordinates; weight: [N] float32 ≥ 0; color: [N, 3] float32
    in [0, 1] (linear light, see `texture.color`); view: [N] int16 index of the view
    each sample came from.
    """

    x: np.ndarray
    y: np.ndarray
    weight: np.ndarray
    color: np.ndarray
    view: np.ndarray

    def __len__(self) -> int:
        return int(self.x.shape[0])


@dataclass
class NormalEquations:
    """AᵀWA as a 9-point stencil [R, R, 9] float64, AᵀW·I [R, R, 3] float64 and the
    per-texel sample weight Σ w·bilinear [R, R] (the stencil's row sums)."""

    stencil: np.ndarray
    rhs: np.ndarray
    weight: np.ndarray

    @property
    def resolution(self) -> int:
        return int(self.stencil.shape[0])

    def splat(self) -> np.ndarray:
        """[R, R, 3] weighted average of the samples per texel (zeros where unobserved)."""
        w = self.weight[..., None]
        return np.where(w > 0, self.rhs / np.where(w > 0, w, 1.0), 0.0)


@njit(cache=True)
def _corners(xf, yf, R):
    """The 4 clamped texel indices (x0, x1, y0, y1) and fractions (fx, fy) of a sample."""
    x0 = int(np.floor(xf))
    y0 = int(np.floor(yf))
    fx = xf - x0
    fy = yf - y0
    xa = min(max(x0, 0), R - 1)
    xb = min(max(x0 + 1, 0), R - 1)
    ya = min(max(y0, 0), R - 1)
    yb = min(max(y0 + 1, 0), R - 1)
    return xa, xb, ya, yb, fx, fy


@njit(cache=True)
def _accumulate(x, y, w, color, R, stencil, rhs, weight):
    cx = np.empty(4, np.int64)
    cy = np.empty(4, np.int64)
    cb = np.empty(4, np.float64)
    for n in range(x.shape[0]):
        wn = w[n]
        if wn <= 0.0:
            continue
        xa, xb, ya, yb, fx, fy = _corners(np.float64(x[n]), np.float64(y[n]), R)
        cx[0], cy[0], cb[0] = xa, ya, (1.0 - fx) * (1.0 - fy)
        cx[1], cy[1], cb[1] = xb, ya, fx * (1.0 - fy)
        cx[2], cy[2], cb[2] = xa, yb, (1.0 - fx) * fy
        cx[3], cy[3], cb[3] = xb, yb, fx * fy
        for a in range(4):
            wa = wn * cb[a]
            if wa == 0.0:
                continue
            ia, ja = cy[a], cx[a]
            weight[ia, ja] += wa
            for c in range(3):
                rhs[ia, ja, c] += wa * color[n, c]
            for b in range(4):
                s = (cy[b] - ia + 1) * 3 + (cx[b] - ja + 1)
                stencil[ia, ja, s] += wa * cb[b]


def normal_equations(samples: Samples, resolution: int) -> NormalEquations:
    """Accumulate AᵀWA (9-point stencil), AᵀW·I and the per-texel weight of `samples`."""
    R = int(resolution)
    stencil = np.zeros((R, R, STENCIL))
    rhs = np.zeros((R, R, 3))
    weight = np.zeros((R, R))
    _accumulate(samples.x, samples.y, samples.weight, samples.color, R, stencil, rhs, weight)
    return NormalEquations(stencil, rhs, weight)


@njit(cache=True, parallel=True)
def _apply(stencil, diag, X, out):
    """out = (AᵀWA + diag(d)) X for X [R, R, 3], d [R, R]."""
    R = X.shape[0]
    for i in prange(R):
        for j in range(R):
            d = diag[i, j]
            acc0 = d * X[i, j, 0]
            acc1 = d * X[i, j, 1]
            acc2 = d * X[i, j, 2]
            for s in range(9):
                m = stencil[i, j, s]
                if m == 0.0:
                    continue
                ii = i + s // 3 - 1
                jj = j + s % 3 - 1
                acc0 += m * X[ii, jj, 0]
                acc1 += m * X[ii, jj, 1]
                acc2 += m * X[ii, jj, 2]
            out[i, j, 0] = acc0
            out[i, j, 1] = acc1
            out[i, j, 2] = acc2


def prior_weight(eq: NormalEquations, prior: float, damping: float) -> np.ndarray:
    """[R, R] float64 per-texel weight μ·W_k + λ of the pull toward the splat."""
    return prior * eq.weight + damping


def apply_system(eq: NormalEquations, damping: float, X: np.ndarray, *, prior: float = 0.0) -> np.ndarray:
    """(AᵀWA + diag(μ·W + λ)) X for a [R, R, 3] texture."""
    out = np.empty_like(X, dtype=np.float64)
    _apply(eq.stencil, prior_weight(eq, prior, damping), np.ascontiguousarray(X, np.float64), out)
    return out


def solve_texture(
    eq: NormalEquations,
    *,
    prior: float = 1.0,
    damping: float = 0.005,
    iterations: int = 4,
    start: np.ndarray | None = None,
) -> np.ndarray:
    """Jacobi-preconditioned CG on (AᵀWA + D) T = AᵀW·I + D·T_splat, D = diag(μ·W + λ),
    from the splat (μ = `prior`, λ = `damping`; see the module docstring).

    Each colour channel is its own system (same matrix): α and β are per channel.
    Returns [R, R, 3] float64.
    """
    if damping <= 0 or prior < 0:
        raise ValueError(f"damping must be > 0 (got {damping}) and prior ≥ 0 (got {prior}): "
                         "the system is singular at unobserved texels without damping")
    splat = eq.splat()
    diag = prior_weight(eq, prior, damping)
    b = eq.rhs + diag[..., None] * splat
    X = (splat if start is None else np.asarray(start, np.float64)).copy()
    inv_diag = 1.0 / (eq.stencil[..., CENTER] + diag)[..., None]

    def apply(V: np.ndarray) -> np.ndarray:
        out = np.empty_like(V)
        _apply(eq.stencil, diag, np.ascontiguousarray(V), out)
        return out

    r = b - apply(X)
    z = r * inv_diag
    p = z.copy()
    rz = np.einsum("ijc,ijc->c", r, z)
    for _ in range(int(iterations)):
        Ap = apply(p)
        pAp = np.einsum("ijc,ijc->c", p, Ap)
        alpha = np.where(pAp > 0, rz / np.where(pAp > 0, pAp, 1.0), 0.0)
        X += alpha * p
        r -= alpha * Ap
        z = r * inv_diag
        rz_new = np.einsum("ijc,ijc->c", r, z)
        beta = np.where(rz > 0, rz_new / np.where(rz > 0, rz, 1.0), 0.0)
        p = z + beta * p
        rz = rz_new
    return X


@njit(cache=True, parallel=True)
def _sample(texture, x, y, out):
    R = texture.shape[0]
    for n in prange(x.shape[0]):
        xa, xb, ya, yb, fx, fy = _corners(np.float64(x[n]), np.float64(y[n]), R)
        for c in range(texture.shape[2]):
            top = (1.0 - fx) * texture[ya, xa, c] + fx * texture[ya, xb, c]
            bottom = (1.0 - fx) * texture[yb, xa, c] + fx * texture[yb, xb, c]
            out[n, c] = (1.0 - fy) * top + fy * bottom


def sample_texture(texture: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear lookup (border-clamped) of an [R, R, C] texture at texel coordinates [N]
    → [N, C] float32; the forward model of the solve."""
    tex = np.ascontiguousarray(texture, np.float32)
    out = np.empty((len(x), tex.shape[2]), np.float32)
    _sample(tex, np.asarray(x, np.float32), np.asarray(y, np.float32), out)
    return out
