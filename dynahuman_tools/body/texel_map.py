"""Texel maps: which triangle (and where on it) each texel of an R×R UV texture covers.

Texel grid convention. Texel (i, j) — row i counted top-down, column j left-right — has
its centre at UV ``((j + 0.5) / R, 1 - (i + 0.5) / R)``: UVs have their origin at the
bottom-left, images at the top-left, so image row 0 holds v near 1. In texel coordinates
``x = u·R − 0.5``, ``y = (1 − v)·R − 0.5`` the centre of texel (i, j) is the integer point
(x=j, y=i).

Three sets of texels, and who uses which:

- ``inside`` [R,R]: the texel centre lies in a UV triangle (true coverage). Where UV
  triangles overlap or share an edge through a centre, the lowest triangle id wins.
- ``valid`` [R,R]: ``inside`` plus a ring ``dilation`` texels wide outside the charts,
  whose texels take the nearest inside texel's triangle with barycentrics extrapolated
  to the ring texel's centre and then clamped (so attributes continue smoothly past a
  chart border). Images produced here (textures, normal/position maps) are defined on
  ``valid``: bilinear sampling near a chart border then reads sensible values.
- The *texel list* (``texel_rows``, ``texel_cols``, ``texel_tri``, ``texel_bary``;
  ``num_texels`` entries): the ``num_inside`` inside texels in row-major order, then one
  *extra* entry per triangle too small to contain any texel centre (at R=256, 13,429 of
  Anny's 27,420 triangles, beside 40,994 inside texels). An extra entry sits at its
  triangle's UV centroid (barycentrics 1/3) and reads image values at the texel holding
  that centroid (made ``valid`` if it was not), so several entries can share a
  (row, col). The list covers every UV triangle; Gaussians are built from it (one per
  entry; the first ``num_inside`` entries alone give one per inside texel). Gather
  per-texel image values with ``image[..., texel_rows, texel_cols]``, not with a mask.

Seams: each face's own UVs are rasterized, so a 3D vertex on a seam gets texels in every
chart it belongs to.
"""

from __future__ import annotations

import hashlib
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numba
import numpy as np
import torch

from dynahuman_tools.errors import DynaError
from dynahuman_tools.io import read_npz, write_npz

FORMAT_VERSION = 1
log = logging.getLogger(__name__)

ArrayLike = np.ndarray | torch.Tensor


@numba.njit(cache=True)
def _rasterize_uv(tex_xy: np.ndarray, resolution: int):
    """Scan each triangle's bounding box; first triangle to cover a texel centre wins.

    tex_xy: [F,3,2] float64 triangle corners in texel coordinates (see module doc).
    Returns tri_id [R,R] int32 (-1 = none) and bary [R,R,3] float64.
    """
    tri_id = np.full((resolution, resolution), -1, np.int32)
    bary = np.zeros((resolution, resolution, 3), np.float64)
    for f in range(tex_xy.shape[0]):
        x0, y0 = tex_xy[f, 0, 0], tex_xy[f, 0, 1]
        x1, y1 = tex_xy[f, 1, 0], tex_xy[f, 1, 1]
        x2, y2 = tex_xy[f, 2, 0], tex_xy[f, 2, 1]
        det = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if det == 0.0:
            continue
        j_lo = max(int(np.ceil(min(x0, x1, x2))), 0)
        j_hi = min(int(np.floor(max(x0, x1, x2))), resolution - 1)
        i_lo = max(int(np.ceil(min(y0, y1, y2))), 0)
        i_hi = min(int(np.floor(max(y0, y1, y2))), resolution - 1)
        for i in range(i_lo, i_hi + 1):
            for j in range(j_lo, j_hi + 1):
                if tri_id[i, j] >= 0:
                    continue
                w1 = ((j - x0) * (y2 - y0) - (x2 - x0) * (i - y0)) / det
                w2 = ((x1 - x0) * (i - y0) - (j - x0) * (y1 - y0)) / det
                w0 = 1.0 - w1 - w2
                if w0 >= 0.0 and w1 >= 0.0 and w2 >= 0.0:
                    tri_id[i, j] = f
                    bary[i, j, 0] = w0
                    bary[i, j, 1] = w1
                    bary[i, j, 2] = w2
    return tri_id, bary


def _texel_xy(uv: np.ndarray, resolution: int) -> np.ndarray:
    """UV [...,2] (origin bottom-left) → texel coordinates (x=column, y=row) [...,2]."""
    uv = np.asarray(uv, np.float64)
    return np.stack([uv[..., 0] * resolution - 0.5, (1.0 - uv[..., 1]) * resolution - 0.5], -1)


def barycentrics(tri_xy: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Unclamped barycentrics of points [N,2] w.r.t. triangles [N,3,2] → [N,3] (outside a
    triangle they extrapolate its plane; a degenerate triangle gives huge, finite values)."""
    a, b, c = tri_xy[:, 0], tri_xy[:, 1], tri_xy[:, 2]
    e1, e2, d = b - a, c - a, points - a
    det = e1[:, 0] * e2[:, 1] - e2[:, 0] * e1[:, 1]
    det = np.where(det == 0.0, 1e-300, det)
    w1 = (d[:, 0] * e2[:, 1] - e2[:, 0] * d[:, 1]) / det
    w2 = (e1[:, 0] * d[:, 1] - d[:, 0] * e1[:, 1]) / det
    return np.stack([1.0 - w1 - w2, w1, w2], -1)


def _clamped(bary: np.ndarray) -> np.ndarray:
    """Project extrapolated barycentrics back onto the triangle (clamp ≥ 0, renormalise)."""
    bary = np.clip(bary, 0.0, None)
    return bary / np.maximum(bary.sum(-1, keepdims=True), 1e-12)


def _uv_areas(tex_xy: np.ndarray, resolution: int) -> np.ndarray:
    """Area of each UV triangle in UV units² [F]."""
    e1 = tex_xy[:, 1] - tex_xy[:, 0]
    e2 = tex_xy[:, 2] - tex_xy[:, 0]
    return 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e2[:, 0] * e1[:, 1]) / resolution**2


def _fingerprint(faces: np.ndarray, uv: np.ndarray, face_uv: np.ndarray) -> str:
    h = hashlib.sha1()
    for a in (faces, uv, face_uv):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def cache_dir() -> Path:
    """Folder of cached texel maps: ``$AVATARDYN_CACHE/texelmap``, else
    ``~/.cache/avatardyn/texelmap``."""
    root = os.environ.get("AVATARDYN_CACHE")
    base = Path(root) if root else Path.home() / ".cache" / "avatardyn"
    return base / "texelmap"


_ARRAYS = ("faces", "uv_area", "tri_id", "bary", "inside", "valid",
           "texel_rows", "texel_cols", "texel_tri", "texel_bary")


@dataclass(eq=False)
class TexelMap:
    """Per-texel triangle ids and barycentrics of one body topology at resolution R.

    See the module docstring for the grid convention and the meaning of ``inside``,
    ``valid`` and the texel list. Barycentrics weight the face's three *vertices*
    (``faces[tri]``), so per-vertex attributes interpolate directly.
    """

    resolution: int
    dilation: int
    topology_id: str
    fingerprint: str
    faces: np.ndarray        # [F,3] int64 vertex indices
    uv_area: np.ndarray      # [F] float64 UV-space triangle areas (UV units²)
    tri_id: np.ndarray       # [R,R] int32, -1 outside valid
    bary: np.ndarray         # [R,R,3] float32, zeros outside valid
    inside: np.ndarray       # [R,R] bool, texel centre covered
    valid: np.ndarray        # [R,R] bool, inside + dilation ring (+ extra-texel hosts)
    texel_rows: np.ndarray   # [N] int32
    texel_cols: np.ndarray   # [N] int32
    texel_tri: np.ndarray    # [N] int32
    texel_bary: np.ndarray   # [N,3] float32
    _torch: dict = field(default_factory=dict, repr=False)

    _memory: ClassVar[dict[tuple[str, int], TexelMap]] = {}

    @property
    def num_texels(self) -> int:
        """Entries of the texel list: inside texels, then extra small-triangle texels."""
        return int(self.texel_rows.shape[0])

    @property
    def num_inside(self) -> int:
        """The first `num_inside` texel-list entries are the inside texels (row-major)."""
        return int(self.inside.sum())

    @classmethod
    def build(
        cls,
        faces: ArrayLike,
        uv: ArrayLike,
        face_uv: ArrayLike,
        resolution: int,
        *,
        dilation: int = 2,
        topology_id: str,
    ) -> TexelMap:
        """Rasterize UV triangles into an R×R texel grid.

        faces: [F,3] vertex indices; uv: [T,2] in [0,1], origin bottom-left; face_uv: [F,3]
        indices into `uv`; resolution: R; dilation: width of the ring outside the charts,
        in texels (Euclidean distance to the nearest inside texel centre).
        """
        faces, uv, face_uv = (_to_numpy(a) for a in (faces, uv, face_uv))
        faces = faces.astype(np.int64)
        face_uv = face_uv.astype(np.int64)
        R = int(resolution)
        tex_xy = _texel_xy(uv[face_uv], R)
        tri_id, bary = _rasterize_uv(tex_xy, R)
        inside = tri_id >= 0

        rows, cols = np.nonzero(inside)
        owned = np.zeros(len(faces), bool)
        owned[tri_id[inside]] = True
        extra = np.flatnonzero(~owned & (_uv_areas(tex_xy, R) > 0))
        centroid = tex_xy[extra].mean(1)
        extra_cols = np.clip(np.rint(centroid[:, 0]), 0, R - 1).astype(np.int64)
        extra_rows = np.clip(np.rint(centroid[:, 1]), 0, R - 1).astype(np.int64)

        valid = inside.copy()
        if dilation > 0 and inside.any():
            # Imported here: the texture-space models load without scipy, which
            # bench/gpu_checks.sh does not carry to a GPU machine (a 35 MB wheel).
            from scipy import ndimage

            dist, (near_i, near_j) = ndimage.distance_transform_edt(~inside, return_indices=True)
            ring = ~inside & (dist <= dilation)
            ri, rj = np.nonzero(ring)
            ring_tri = tri_id[near_i[ring], near_j[ring]]
            tri_id[ri, rj] = ring_tri
            bary[ri, rj] = _clamped(barycentrics(tex_xy[ring_tri], np.stack([rj, ri], -1)))
            valid |= ring
        # An extra texel must read a defined image value at its host texel.
        orphan = np.flatnonzero(~valid[extra_rows, extra_cols])
        _, first = np.unique(extra_rows[orphan] * R + extra_cols[orphan], return_index=True)
        f, i, j = extra[orphan[first]], extra_rows[orphan[first]], extra_cols[orphan[first]]
        tri_id[i, j] = f
        bary[i, j] = _clamped(barycentrics(tex_xy[f], np.stack([j, i], -1)))
        valid[i, j] = True

        texel_rows = np.concatenate([rows, extra_rows]).astype(np.int32)
        texel_cols = np.concatenate([cols, extra_cols]).astype(np.int32)
        texel_tri = np.concatenate([tri_id[rows, cols], extra]).astype(np.int32)
        texel_bary = np.concatenate([bary[rows, cols], np.full((len(extra), 3), 1.0 / 3.0)])
        bary[~valid] = 0.0
        return cls(
            resolution=R,
            dilation=int(dilation),
            topology_id=str(topology_id),
            fingerprint=_fingerprint(faces, uv, face_uv),
            faces=faces,
            uv_area=_uv_areas(tex_xy, R),
            tri_id=tri_id,
            bary=bary.astype(np.float32),
            inside=inside,
            valid=valid,
            texel_rows=texel_rows,
            texel_cols=texel_cols,
            texel_tri=texel_tri,
            texel_bary=texel_bary.astype(np.float32),
        )

    @classmethod
    def for_body(cls, body: Any, resolution: int) -> TexelMap:
        """The texel map of `body`'s topology at `resolution`, cached in memory and on disk.

        body: anything with `faces`, `uv`, `face_uv` and `topology_id` (a `BodyModel`).
        The disk cache lives in :func:`cache_dir` as ``<topology_id>_<R>.npz``; a file whose
        topology fingerprint or format differs is rebuilt.
        """
        key = (str(body.topology_id), int(resolution))
        if key in cls._memory:
            return cls._memory[key]
        faces, uv, face_uv = (_to_numpy(a) for a in (body.faces, body.uv, body.face_uv))
        fingerprint = _fingerprint(faces.astype(np.int64), uv, face_uv.astype(np.int64))
        path = cache_dir() / f"{key[0]}_{key[1]}.npz"
        tmap = cls._load_if_current(path, fingerprint)
        if tmap is None:
            tmap = cls.build(faces, uv, face_uv, resolution, topology_id=key[0])
            tmap.save(path)
        cls._memory[key] = tmap
        return tmap

    @classmethod
    def _load_if_current(cls, path: Path, fingerprint: str) -> TexelMap | None:
        """The cached map at `path`, or None (rebuilt by the caller) when it is missing,
        damaged, of another format or of another topology: a cache is never fatal."""
        if not path.is_file():
            return None
        try:
            tmap = cls.load(path)
        except (DynaError, ValueError, KeyError) as e:
            log.warning("texel map cache %s is unusable (%s); rebuilding it", path, e)
            return None
        return tmap if tmap.fingerprint == fingerprint else None

    def save(self, path: str | Path) -> None:
        """Write the map as an `.npz` (no pickles), atomically."""
        meta = np.array([self.topology_id, self.fingerprint])
        write_npz(path, format_version=np.int32(FORMAT_VERSION), meta=meta,
                  resolution=np.int32(self.resolution), dilation=np.int32(self.dilation),
                  **{name: getattr(self, name) for name in _ARRAYS})

    @classmethod
    def load(cls, path: str | Path) -> TexelMap:
        """Read a map written by :meth:`save`; ValueError if its format version differs,
        KeyError if an array is missing, DynaError if the file is missing or damaged."""
        z = read_npz(path, fix="delete it: the texel map is rebuilt when next needed")
        if int(z["format_version"]) != FORMAT_VERSION:
            raise ValueError(f"{path}: texel map format {int(z['format_version'])}")
        topology_id, fingerprint = (str(s) for s in z["meta"])
        return cls(resolution=int(z["resolution"]), dilation=int(z["dilation"]),
                   topology_id=topology_id, fingerprint=fingerprint,
                   **{name: z[name] for name in _ARRAYS})

    def interpolate(self, attr: ArrayLike) -> ArrayLike:
        """Per-vertex attributes as a texture image, zeros outside `valid`.

        attr: [V,C] or [B,V,C], numpy or torch (differentiable). Returns [R,R,C] or
        [B,R,R,C] of the same type, dtype and device (torch: a permuted view).
        """
        R = self.resolution
        pix, verts, bary = self._lookup("valid", attr)
        batched, a = _batched(attr)
        values = _weighted_gather(a, verts, bary)  # [M,B,C]
        if isinstance(a, torch.Tensor):
            out = values.new_zeros(R * R, *values.shape[1:]).index_copy(0, pix, values)
        else:
            out = np.zeros((R * R, *values.shape[1:]), values.dtype)
            out[pix] = values
        out = out.reshape(R, R, *values.shape[1:])
        out = out.permute(2, 0, 1, 3) if isinstance(out, torch.Tensor) else out.transpose(2, 0, 1, 3)
        return out if batched else out[0]

    def interpolate_texels(self, attr: ArrayLike) -> ArrayLike:
        """Per-vertex attributes at each texel-list entry: [V,C] → [N,C], [B,V,C] → [B,N,C]."""
        _, verts, bary = self._lookup("texels", attr)
        batched, a = _batched(attr)
        out = _weighted_gather(a, verts, bary)
        out = out.permute(1, 0, 2) if isinstance(out, torch.Tensor) else out.transpose(1, 0, 2)
        return out if batched else out[0]

    def footprint(self, vertices: ArrayLike) -> ArrayLike:
        """World-space edge length of the surface patch each texel-list entry stands for.

        For a texel: sqrt(3D area / UV area × texel area) of its triangle; for an extra
        (sub-texel) triangle: sqrt(its 3D area), since it stands for the whole triangle.
        vertices: [V,3] or [B,V,3] (numpy or torch) → [N] or [B,N].
        """
        batched, v = _batched(vertices)
        lib = torch if isinstance(v, torch.Tensor) else np
        tri = self.texel_tri
        f = self.faces[tri]
        if lib is torch:
            f = torch.as_tensor(f, device=v.device)
        p0, p1, p2 = v[:, f[:, 0]], v[:, f[:, 1]], v[:, f[:, 2]]
        cross = lib.cross(p1 - p0, p2 - p0, **({"dim": -1} if lib is torch else {"axis": -1}))
        area3d = 0.5 * (cross**2).sum(-1) ** 0.5
        ratio = 1.0 / np.maximum(self.uv_area[tri] * self.resolution**2, 1e-12)
        ratio[self.num_inside:] = 1.0
        ratio = torch.as_tensor(ratio, dtype=v.dtype, device=v.device) if lib is torch else ratio
        out = (area3d * ratio) ** 0.5
        return out if batched else out[0]

    def _lookup(self, which: str, like: ArrayLike):
        """(flat pixel index, vertex ids [M,3], barycentrics [M,3]) for `which` texels."""
        if which == "valid":
            pix = np.flatnonzero(self.valid.reshape(-1))
            tri = self.tri_id.reshape(-1)[pix]
            bary = self.bary.reshape(-1, 3)[pix]
        else:
            pix, tri, bary = None, self.texel_tri, self.texel_bary
        verts = self.faces[tri]
        if not isinstance(like, torch.Tensor):
            return pix, verts, bary.astype(like.dtype if like.dtype.kind == "f" else np.float32)
        key = (which, like.device, like.dtype)
        if key not in self._torch:
            self._torch[key] = (
                None if pix is None else torch.as_tensor(pix, device=like.device),
                torch.as_tensor(verts, device=like.device),
                torch.as_tensor(bary, device=like.device, dtype=like.dtype),
            )
        return self._torch[key]


def _to_numpy(a: ArrayLike) -> np.ndarray:
    return a.detach().cpu().numpy() if isinstance(a, torch.Tensor) else np.asarray(a)


def _batched(a: ArrayLike) -> tuple[bool, ArrayLike]:
    """(whether `a` [B?,V,C] had a batch dimension, `a` with one)."""
    return (True, a) if a.ndim == 3 else (False, a[None])


def _weighted_gather(a: ArrayLike, verts: ArrayLike, bary: ArrayLike) -> ArrayLike:
    """Σ_k bary[:,k] · a[:, verts[:,k]] for a [B,V,C] → [M,B,C].

    Gathers whole rows of a vertex-major [V, B·C] copy: on CPU its backward (an index_add
    of contiguous rows) is ~20× faster than that of `a[:, idx]`.
    """
    batch, num_vertices, channels = a.shape
    if isinstance(a, torch.Tensor):
        rows = a.permute(1, 0, 2).reshape(num_vertices, batch * channels)
        out = sum(rows.index_select(0, verts[:, k]) * bary[:, k, None] for k in range(3))
    else:
        rows = a.transpose(1, 0, 2).reshape(num_vertices, batch * channels)
        out = sum(rows[verts[:, k]] * bary[:, k, None] for k in range(3))
    return out.reshape(-1, batch, channels)
