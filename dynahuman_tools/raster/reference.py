"""A slow, obviously correct rasterizer: float64 ray–triangle tests at every pixel centre."""

from __future__ import annotations

import numpy as np

from dynahuman_tools.camera import Camera
from dynahuman_tools.raster.rasterize import Fragments


def _pixel_rays(camera: Camera) -> np.ndarray:
    """[H, W, 3] camera-frame ray directions with z = 1 through the pixel centres."""
    v, u = np.mgrid[0 : camera.height, 0 : camera.width].astype(np.float64)
    pix = np.stack([u, v, np.ones_like(u)], axis=-1)
    return pix @ np.linalg.inv(camera.K).T


def rasterize_reference(
    vertices: np.ndarray, faces: np.ndarray, camera: Camera, *, near: float = 1e-3
) -> Fragments:
    """Möller–Trumbore intersection of every pixel ray with every face (nearest hit wins).

    Same conventions as `rasterize` (pinhole, distortion ignored, faces with a vertex
    closer than `near` skipped), except that centres exactly on an edge count as
    inside every face sharing it. Meant for tests: O(pixels × faces).

    Args:
        vertices: [V, 3] world coordinates.
        faces: [F, 3] vertex indices.
        camera: the view.

    Returns:
        Fragments with B = 1.
    """
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    pc = camera.to_camera(np.asarray(vertices, dtype=np.float64))
    keep = np.flatnonzero((pc[faces, 2] >= near).all(axis=1))
    p0, p1, p2 = (pc[faces[keep, k]] for k in range(3))
    e1, e2 = p1 - p0, p2 - p0
    H, W = camera.height, camera.width
    tri_id = np.full((H, W), -1, np.int32)
    bary = np.zeros((H, W, 3), np.float64)
    depth = np.full((H, W), np.inf)
    rays = _pixel_rays(camera)
    with np.errstate(divide="ignore", invalid="ignore"):
        for row in range(H):
            r = rays[row][:, None, :]  # [W, 1, 3] against [F, 3]
            pvec = np.cross(r, e2)
            det = np.einsum("wfk,fk->wf", pvec, e1)
            tvec = -p0
            u = np.einsum("fk,wfk->wf", tvec, pvec) / det
            qvec = np.cross(tvec, e1)
            v = np.einsum("wk,fk->wf", rays[row], qvec) / det
            z = np.einsum("fk,fk->f", e2, qvec)[None] / det
            hit = (det != 0) & (u >= 0) & (v >= 0) & (u + v <= 1) & (z > 0)
            z = np.where(hit, z, np.inf)
            best = np.argmin(z, axis=1)
            cols = np.flatnonzero(np.isfinite(z[np.arange(W), best]))
            f = best[cols]
            tri_id[row, cols] = keep[f]
            depth[row, cols] = z[cols, f]
            bary[row, cols] = np.stack(
                [1 - u[cols, f] - v[cols, f], u[cols, f], v[cols, f]], axis=1
            )
    return Fragments(
        tri_id=tri_id[None],
        bary=bary[None].astype(np.float32),
        depth=depth[None].astype(np.float32),
    )
