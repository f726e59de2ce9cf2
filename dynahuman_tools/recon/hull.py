"""Visual hull as an implicit function of silhouette signed distances.

For each view, a signed distance image of its mask (pixels, positive outside the
person) is sampled at a point's projection and converted to meters at the point's
depth. The hull is where the largest of these per-view distances is ≤ 0: a point is
outside as soon as one view sees it outside its silhouette. Tolerating `max_misses`
views that wrongly reject (a mask missing a limb) means taking the
(`max_misses` + 1)-th largest instead. Interpolating the distance images gives the
surface sub-voxel accuracy, so a modest grid suffices.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from dynahuman_tools.camera import Camera
from dynahuman_tools.imaging import inside_image, sample_bilinear
from dynahuman_tools.recon import kernels

_UNKNOWN = np.float32(np.nan)
FAR = np.float32(1.0)  # hull value (m) of points a view cannot see at all


def silhouette_sdf(mask: np.ndarray) -> np.ndarray:
    """[H, W] bool mask → [H, W] float32 signed distance in pixels (> 0 outside the person).

    The boundary lies half-way between an inside and an outside pixel centre, hence ±0.5.
    """
    inside = mask.astype(np.uint8)
    dist_out = cv2.distanceTransform(1 - inside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    dist_in = cv2.distanceTransform(inside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.where(inside > 0, 0.5 - dist_in, dist_out - 0.5).astype(np.float32)


def silhouette_is_complete(mask: np.ndarray) -> bool:
    """True when the person does not touch the image border, so the view saw all of them."""
    return not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


def per_view_distances(points: np.ndarray, cameras: list[Camera], sdfs: list[np.ndarray]) -> np.ndarray:
    """[N, 3] points → [C, N] metric signed silhouette distances (NaN where a view abstains).

    A view whose silhouette is complete (see `silhouette_is_complete`) rejects what it
    cannot see: off-image points get the border distance plus their distance past the
    border, points behind it `FAR`. A view that cut the person off abstains there instead.
    """
    out = np.empty((len(cameras), len(points)), dtype=np.float32)
    for k, (cam, sdf) in enumerate(zip(cameras, sdfs)):
        complete = silhouette_is_complete(sdf < 0)
        depth = cam.depth(points)
        uv = cam.project(points)
        past = np.maximum(np.maximum(-0.5 - uv, uv - [cam.width - 0.5, cam.height - 0.5]).max(axis=1), 0)
        d = (sample_bilinear(sdf, uv) + past) * np.maximum(depth, 1e-6) * (2.0 / (cam.fx + cam.fy))
        if complete:
            d[depth <= 0] = FAR
        else:
            d[~inside_image(uv, cam.width, cam.height) | (depth <= 0)] = _UNKNOWN
        out[k] = d
    return out


def visual_hull_sdf(
    points: np.ndarray, cameras: list[Camera], sdfs: list[np.ndarray], max_misses: int = 0
) -> np.ndarray:
    """[N, 3] points → [N] hull implicit value in meters (≤ 0 inside the hull).

    Views that do not see a point abstain; a point seen by fewer than two views is outside,
    and at least two views must agree that it is inside (`max_misses` is capped at
    `seen − 2`). Runs the fused numba kernel; `visual_hull_sdf_reference` is the numpy definition.
    """
    return kernels.hull_values(
        np.ascontiguousarray(points, dtype=np.float32),
        kernels.pack_cameras(cameras, [silhouette_is_complete(s < 0) for s in sdfs]),
        kernels.stack_images(sdfs),
        int(max_misses),
        FAR,
    )


def visual_hull_sdf_reference(
    points: np.ndarray, cameras: list[Camera], sdfs: list[np.ndarray], max_misses: int = 0
) -> np.ndarray:
    """Numpy reference of `visual_hull_sdf` (tests compare the kernel against it)."""
    d = per_view_distances(points, cameras, sdfs)
    seen = np.isfinite(d)
    n_seen = seen.sum(axis=0)
    ranked = -np.sort(-np.where(seen, d, -np.inf), axis=0)
    k = np.clip(np.minimum(max_misses, n_seen - 2), 0, None)
    kth_largest = np.take_along_axis(ranked, k[None], axis=0)[0]
    return np.where(n_seen >= 2, kth_largest, FAR).astype(np.float32)


@dataclass
class HullGrid:
    """A regular grid of hull values: `values[i, j, k]` at `origin + (i, j, k) * voxel`."""

    origin: np.ndarray
    voxel: float
    values: np.ndarray

    def points(self, index: np.ndarray) -> np.ndarray:
        """[N, 3] integer grid indices → [N, 3] world points."""
        return self.origin + index * self.voxel


def grid_points(lo: np.ndarray, shape: tuple[int, int, int], voxel: float) -> np.ndarray:
    """[X*Y*Z, 3] world coordinates of a grid's nodes, C order."""
    axes = [lo[d] + np.arange(shape[d]) * voxel for d in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def capture_bounds(
    cameras: list[Camera], sdfs: list[np.ndarray], max_misses: int = 0, cells: int = 40
) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box [lo, hi] around the person, from two coarse carves.

    The first search volume is centred where the optical axes meet (least squares) and
    sized by the cameras' distance to it, so nothing assumes an up axis or a scale; the
    second carve tightens the box to a few centimetres.
    """
    centers = np.stack([c.center for c in cameras])
    dirs = np.stack([c.viewing_direction for c in cameras])
    projectors = np.eye(3)[None] - dirs[:, :, None] * dirs[:, None, :]
    focus = np.linalg.lstsq(projectors.sum(0), np.einsum("cij,cj->i", projectors, centers), rcond=None)[0]
    half = np.median(np.linalg.norm(centers - focus, axis=1))
    lo, hi = focus - half, focus + half
    for _ in range(2):
        voxel = float((hi - lo).max()) / (cells - 1)
        shape = tuple(int(np.ceil((hi[d] - lo[d]) / voxel)) + 1 for d in range(3))
        pts = grid_points(lo, shape, voxel)
        inside = visual_hull_sdf(pts, cameras, sdfs, max_misses) <= voxel
        if not inside.any():
            break
        occupied = pts[inside]
        lo, hi = occupied.min(axis=0) - 2 * voxel, occupied.max(axis=0) + 2 * voxel
    return lo, hi


def carve(
    cameras: list[Camera],
    sdfs: list[np.ndarray],
    lo: np.ndarray,
    hi: np.ndarray,
    voxel: float,
    max_misses: int = 0,
    coarse_factor: int = 4,
) -> HullGrid:
    """Hull values on a grid of `voxel` spacing over [lo, hi], coarse-to-fine.

    A grid `coarse_factor` times coarser is evaluated everywhere; the fine grid is then
    evaluated only in the band where the coarse values say the surface may pass, and
    elsewhere takes the coarse value (its sign is all marching cubes needs there).
    """
    shape = tuple(int(np.ceil((hi[d] - lo[d]) / voxel)) + 1 for d in range(3))
    coarse_voxel = voxel * coarse_factor
    coarse_shape = tuple(int(np.ceil((shape[d] - 1) / coarse_factor)) + 1 for d in range(3))
    coarse = visual_hull_sdf(grid_points(lo, coarse_shape, coarse_voxel), cameras, sdfs, max_misses)
    coarse = coarse.reshape(coarse_shape)
    idx = [np.minimum(np.arange(shape[d]) // coarse_factor, coarse_shape[d] - 1) for d in range(3)]
    upsampled = coarse[np.ix_(*idx)]
    band = _dilate_band(np.abs(coarse) < 1.5 * np.sqrt(3) * coarse_voxel)[np.ix_(*idx)]
    values = upsampled.astype(np.float32)
    band_index = np.argwhere(band)
    values[band] = visual_hull_sdf(lo + band_index * voxel, cameras, sdfs, max_misses)
    return HullGrid(origin=np.asarray(lo, dtype=np.float64), voxel=float(voxel), values=values)


def _dilate_band(band: np.ndarray) -> np.ndarray:
    """Grow a 3D boolean band by one cell in every direction (26-neighbourhood)."""
    return ndimage.binary_dilation(band, structure=np.ones((3, 3, 3), dtype=bool))
