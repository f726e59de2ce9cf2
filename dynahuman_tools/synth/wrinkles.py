"""Cloth wrinkles at texel resolution: shading normals, fold cavities and the radiance atlas.

The fold height field h (`synth.dynamics`) is evaluated at every valid texel of the
render atlas, where the mesh (1–2 cm between vertices) cannot carry it. Per frame:

- the *shading normal* of the wrinkled surface S = B + h n_B over the posed base surface B
  (the clothed body without folds): n ∝ n_B − ∇_B h, the surface gradient of h taken on
  B. ∇h comes from finite differences of h over texel neighbours of the same UV chart
  (central where both neighbours exist, one-sided at chart borders), mapped to 3D through
  each face's posed texel → surface Jacobian J: ∇h = J (JᵀJ)⁻¹ (∂h/∂x, ∂h/∂y);
- a *cavity* factor clip(1 − `CAVITY_GAIN` · max(0, Δh), `CAVITY_MIN`, 1) from the folds'
  Laplacian Δh (evaluated analytically with h, `dynamics.fold_height`): fold valleys
  (Δh > 0) get less light, like ambient occlusion in a groove;
- the *radiance atlas* albedo × Lambert(n) × cavity (lights fixed in the world, so the
  shading is view-independent and can be done in texture space).

The renderer reads the radiance atlas bilinearly per pixel sample, and the GT texture is
the same atlas box-filtered to the texture resolution: photos and GT agree by
construction. Dilation-ring texels take the face plane's *extrapolated* barycentrics
(not the texel map's clamped ones), so h continues smoothly past chart borders and the
differences at border texels stay meaningful; neighbours in another UV chart are never
differenced.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from dynahuman_tools.body.texel_map import TexelMap, barycentrics
from dynahuman_tools.synth.shading import lambert, normalize

CAVITY_GAIN = 4e-3  # m: Δh ≥ 175 /m (the valley of a 1.1 cm, 5 cm sinusoid) hits CAVITY_MIN
CAVITY_MIN = 0.3

# Neighbour offsets (row, column) used by the finite differences.
_EAST, _WEST, _SOUTH, _NORTH = (0, 1), (0, -1), (1, 0), (-1, 0)


def uv_charts(face_uv: np.ndarray) -> np.ndarray:
    """[F] chart id of each face: faces sharing a UV vertex are in the same chart."""
    n_uv = int(face_uv.max()) + 1
    i = face_uv[:, [0, 1, 2]].ravel()
    j = face_uv[:, [1, 2, 0]].ravel()
    graph = coo_matrix((np.ones(len(i)), (i, j)), shape=(n_uv, n_uv))
    _, labels = connected_components(graph, directed=False)
    return labels[face_uv[:, 0]]


def texel_edge_inverse(corner_xy: np.ndarray) -> np.ndarray:
    """[F, 2, 2] inverse of each face's texel-space edge matrix [q1 − q0, q2 − q0] (zeros
    for faces degenerate in UV)."""
    dx1, dy1 = corner_xy[:, 1, 0] - corner_xy[:, 0, 0], corner_xy[:, 1, 1] - corner_xy[:, 0, 1]
    dx2, dy2 = corner_xy[:, 2, 0] - corner_xy[:, 0, 0], corner_xy[:, 2, 1] - corner_xy[:, 0, 1]
    det = dx1 * dy2 - dx2 * dy1
    inv = np.where(np.abs(det) > 1e-12, 1.0 / np.where(det == 0, 1.0, det), 0.0)
    return np.stack([np.stack([dy2, -dx2], -1), np.stack([-dy1, dx1], -1)], -2) * inv[:, None, None]


def face_gradient_basis(vertices: np.ndarray, faces: np.ndarray,
                        edge_inverse: np.ndarray) -> np.ndarray:
    """[F, 3, 2] per face the surface gradients of the texel coordinates x and y.

    A function f on the face with texel derivatives (f_x, f_y) has the surface gradient
    basis @ (f_x, f_y) = J (JᵀJ)⁻¹ (f_x, f_y), J the face's texel → surface Jacobian.
    vertices: [V, 3]; edge_inverse: `texel_edge_inverse`. Degenerate faces get zeros.
    """
    p = vertices[faces]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    j0 = e1 * edge_inverse[:, 0, 0, None] + e2 * edge_inverse[:, 1, 0, None]  # ∂P/∂x
    j1 = e1 * edge_inverse[:, 0, 1, None] + e2 * edge_inverse[:, 1, 1, None]  # ∂P/∂y
    g00, g01, g11 = (j0 * j0).sum(1), (j0 * j1).sum(1), (j1 * j1).sum(1)
    det = g00 * g11 - g01 * g01
    inv = np.where(det > 1e-20, 1.0 / np.where(det > 1e-20, det, 1.0), 0.0)[:, None]
    b0 = (j0 * g11[:, None] - j1 * g01[:, None]) * inv
    b1 = (j1 * g00[:, None] - j0 * g01[:, None]) * inv
    return np.stack([b0, b1], -1)


@dataclass
class TexelSurface:
    """The valid texels of one atlas as surface samples, with their chart neighbours.

    pix: [N] flat indices (row-major) of `tmap.valid`; tri: [N] faces; bary: [N, 3]
    extrapolated barycentrics; neighbour[(di, dj)]: [N] index into the N texels of the
    texel at (row + di, col + dj) in the same chart, −1 if none; footprint: [N] rest texel
    edge length (m).
    """

    tmap: TexelMap
    faces: np.ndarray
    corner_xy: np.ndarray
    edge_inverse: np.ndarray
    pix: np.ndarray
    tri: np.ndarray
    bary: np.ndarray
    neighbour: dict[tuple[int, int], np.ndarray]
    footprint: np.ndarray

    @classmethod
    def build(cls, tmap: TexelMap, rest: np.ndarray, uv: np.ndarray,
              face_uv: np.ndarray) -> TexelSurface:
        R = tmap.resolution
        faces = tmap.faces
        corner_xy = np.stack([uv[:, 0] * R - 0.5, (1.0 - uv[:, 1]) * R - 0.5], -1)[face_uv]
        pix = np.flatnonzero(tmap.valid.ravel())
        rows, cols = np.divmod(pix, R)
        tri = tmap.tri_id.ravel()[pix]
        bary = barycentrics(corner_xy[tri], np.stack([cols, rows], -1).astype(np.float64))
        chart = np.full(R * R, -1, np.int64)
        chart[pix] = uv_charts(face_uv)[tri]
        slot = np.full(R * R, -1, np.int64)
        slot[pix] = np.arange(len(pix))
        neighbour = {}
        for di, dj in (_EAST, _WEST, _SOUTH, _NORTH):
            r2, c2 = rows + di, cols + dj
            inside = (r2 >= 0) & (r2 < R) & (c2 >= 0) & (c2 < R)
            other = np.where(inside, r2 * R + c2, 0)
            same = inside & (chart[other] == chart[pix])
            neighbour[(di, dj)] = np.where(same, slot[other], -1)
        p = rest[faces]
        area3 = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
        footprint = np.sqrt(area3 / np.maximum(tmap.uv_area * R * R, 1e-12))[tri]
        return cls(tmap=tmap, faces=faces, corner_xy=corner_xy,
                   edge_inverse=texel_edge_inverse(corner_xy), pix=pix, tri=tri, bary=bary,
                   neighbour=neighbour, footprint=footprint.astype(np.float32))

    @property
    def count(self) -> int:
        return len(self.pix)

    def interpolate(self, attr: np.ndarray) -> np.ndarray:
        """Per-vertex attributes [V, C] at the texels (extrapolated barycentrics) → [N, C],
        in the attribute's float precision."""
        corners = self._corners
        bary = self._bary32 if attr.dtype == np.float32 else self.bary
        return sum(attr[corners[:, k]] * bary[:, k, None] for k in range(3))

    @cached_property
    def _corners(self) -> np.ndarray:
        return self.faces[self.tri]

    @cached_property
    def _bary32(self) -> np.ndarray:
        return self.bary.astype(np.float32)

    @cached_property
    def _stencils(self) -> dict[str, tuple[np.ndarray, ...]]:
        """Per axis: gather indices and weights of the first difference (`gradient`):
        central where both neighbours exist, one-sided where one does, else zero."""
        me = np.arange(self.count)
        out = {}
        for axis, (plus, minus) in (("x", (_EAST, _WEST)), ("y", (_SOUTH, _NORTH))):
            jp, jm = self.neighbour[plus], self.neighbour[minus]
            okp, okm = jp >= 0, jm >= 0
            both = okp & okm
            wp = np.where(both, 0.5, np.where(okp, 1.0, 0.0)).astype(np.float32)
            wm = np.where(both, -0.5, np.where(okm, -1.0, 0.0)).astype(np.float32)
            out[axis] = (np.where(okp, jp, me), np.where(okm, jm, me), wp, wm, -(wp + wm))
        return out

    def gradient(self, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(h_x, h_y) [N] each, texel units, of per-texel values h [N]: finite differences
        between neighbours of the same chart."""
        out = []
        for axis in ("x", "y"):
            jp, jm, wp, wm, wc = self._stencils[axis]
            out.append(wp * h[jp] + wm * h[jm] + wc * h)
        return out[0], out[1]

    def shading(self, h: np.ndarray, laplacian: np.ndarray, base_vertices: np.ndarray,
                base_normals: np.ndarray) -> np.ndarray:
        """[N] float32 shading factor Lambert(n) × cavity of the wrinkled surface (module doc).

        h, laplacian: [N] float32 fold heights (m) and their Laplacian (1/m);
        base_vertices / base_normals: [V, 3] posed base surface.
        """
        n = self.interpolate(base_normals.astype(np.float32))
        if not np.any(h):
            return lambert(normalize(n))
        hx, hy = self.gradient(h)
        basis = face_gradient_basis(base_vertices, self.faces, self.edge_inverse)
        b = basis.astype(np.float32)[self.tri]
        n = normalize(normalize(n) - b[..., 0] * hx[:, None] - b[..., 1] * hy[:, None])
        cavity = np.clip(1.0 - CAVITY_GAIN * np.maximum(laplacian, 0.0), CAVITY_MIN, 1.0)
        return lambert(n) * cavity.astype(np.float32)

    def image(self, values: np.ndarray) -> np.ndarray:
        """Per-texel values [N, ...] as an [R, R, ...] float32 image, zeros off `valid`."""
        R = self.tmap.resolution
        out = np.zeros((R * R,) + values.shape[1:], np.float32)
        out[self.pix] = values
        return out.reshape((R, R) + values.shape[1:])
