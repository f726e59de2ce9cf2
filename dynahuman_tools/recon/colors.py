"""Point colours from the least oblique view that sees each point."""

from __future__ import annotations

import numpy as np
import trimesh

from dynahuman_tools.camera import Camera
from dynahuman_tools.imaging import sample_bilinear
from dynahuman_tools.raster import Fragments, rasterize


def rasterize_mesh(mesh: trimesh.Trimesh, cameras: list[Camera]) -> list[Fragments]:
    """The mesh seen by each camera's pinhole part (the rasterizer ignores distortion).

    Returns one single-view `Fragments` per camera; cameras of equal size are rasterized
    together (the rasterizer batches views of one size).
    """
    vertices, faces = np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces)
    out: list[Fragments | None] = [None] * len(cameras)
    for size in {(c.width, c.height) for c in cameras}:
        index = [k for k, c in enumerate(cameras) if (c.width, c.height) == size]
        frags = rasterize(vertices, faces, [cameras[k].undistorted() for k in index])
        for b, k in enumerate(index):
            out[k] = Fragments(frags.tri_id[b : b + 1], frags.bary[b : b + 1], frags.depth[b : b + 1])
    return out


def visibility(
    points: np.ndarray, frags: list[Fragments], cameras: list[Camera], tolerance: float = 0.01
) -> np.ndarray:
    """[C, N] bool: point n is in view c's image and not hidden behind the mesh.

    `frags` is `rasterize_mesh` of the surface; a point is visible when its depth is
    within `tolerance` meters of the z-buffer at its undistorted pixel.
    """
    pinholes = [c.undistorted() for c in cameras]
    vis = np.zeros((len(cameras), len(points)), dtype=bool)
    for k, cam in enumerate(pinholes):
        uv = np.rint(cam.project(points)).astype(np.int64)
        depth = cam.depth(points)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height) & (depth > 0)
        zbuf = np.full(len(points), np.inf, dtype=np.float32)
        zbuf[ok] = frags[k].depth[0, uv[ok, 1], uv[ok, 0]]
        vis[k] = ok & (depth <= zbuf + tolerance)
    return vis


def silhouette_agreement(frags: list[Fragments], masks: list[np.ndarray]) -> np.ndarray:
    """[C] intersection-over-union of each view's mask with the hull's rasterized silhouette.

    A view far below the others has a mask that disagrees with the rest (offset masks,
    bad calibration); with distortion the comparison is approximate near the border.
    """
    ious = []
    for k, mask in enumerate(masks):
        hull = frags[k].tri_id[0] >= 0
        union = np.logical_or(hull, mask).sum()
        ious.append(np.logical_and(hull, mask).sum() / max(union, 1))
    return np.asarray(ious)


def least_oblique_colors(
    points: np.ndarray,
    normals: np.ndarray,
    visible: np.ndarray,
    cameras: list[Camera],
    images: list[np.ndarray],
) -> np.ndarray:
    """[N, 3] uint8 colours, each sampled (bilinear) in the visible view facing it most directly.

    Points no view sees get grey (128).
    """
    cos = np.full(visible.shape, -np.inf, dtype=np.float32)
    for k, cam in enumerate(cameras):
        to_cam = cam.center[None] - points
        to_cam /= np.linalg.norm(to_cam, axis=1, keepdims=True)
        cos[k] = np.where(visible[k], np.einsum("nd,nd->n", normals, to_cam), -np.inf)
    best = cos.argmax(axis=0)
    colors = np.full((len(points), 3), 128, dtype=np.uint8)
    for k, (cam, image) in enumerate(zip(cameras, images)):
        sel = (best == k) & np.isfinite(cos[k])
        if not sel.any():
            continue
        colors[sel] = sample_bilinear(image, cam.project(points[sel]))
    return colors
