"""From photos to texture-space samples: which cameras, which pixels, what weight.

Visibility is the rasterized front surface: every pixel whose centre the (back-face
culled) posed mesh covers maps, through its face's UVs and the perspective-correct
barycentrics, to one texture-space point. Cameras with lens distortion are used as
their undistorted pinholes: images and masks are resampled into them first.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numba import njit, prange

from dynahuman_tools.camera import Camera
from dynahuman_tools.raster import Fragments, rasterize
from dynahuman_tools.texture.color import srgb8_to_linear_table
from dynahuman_tools.texture.solve import Samples
from dynahuman_tools.texture.weights import edge_weights


@dataclass(frozen=True)
class SampleWeights:
    """Parameters of the per-pixel weight (see `texture.weights`)."""

    angle_power: float = 2.0
    min_cos: float = 0.1
    edge_px: float = 3.0
    depth_edge: float = 0.03


def select_views(cameras: Sequence[Camera], count: int) -> list[int]:
    """Indices of up to `count` cameras spread evenly: greedy farthest-point sampling of
    the camera centres' directions from their centroid, starting from the first camera.
    Returns them in the cameras' order."""
    if count >= len(cameras):
        return list(range(len(cameras)))
    centers = np.stack([c.center for c in cameras])
    dirs = centers - centers.mean(0)
    dirs /= np.maximum(np.linalg.norm(dirs, axis=1, keepdims=True), 1e-9)
    chosen = [0]
    dist = np.linalg.norm(dirs - dirs[0], axis=1)
    while len(chosen) < count:
        k = int(np.argmax(dist))
        chosen.append(k)
        dist = np.minimum(dist, np.linalg.norm(dirs - dirs[k], axis=1))
    return sorted(chosen)


def corner_texel_coords(uv: np.ndarray, face_uv: np.ndarray, resolution: int) -> np.ndarray:
    """[F, 3, 2] float32 texel coordinates (x = u·R − 0.5, y = (1 − v)·R − 0.5) of every
    face corner; uv [T, 2] has its origin at the bottom-left."""
    uv = np.asarray(uv, np.float64)
    xy = np.stack([uv[:, 0] * resolution - 0.5, (1.0 - uv[:, 1]) * resolution - 0.5], -1)
    return xy[np.asarray(face_uv)].astype(np.float32)


@njit(cache=True, parallel=True)
def _gather(tri_id, bary, images, weights, corner_xy, faces, vertices, face_normals,
            centers, offsets, power, min_cos, lut, out_x, out_y, out_w, out_c, out_v):
    B, H, W = tri_id.shape
    for b in prange(B):
        k = offsets[b]
        cx, cy, cz = centers[b, 0], centers[b, 1], centers[b, 2]
        for i in range(H):
            for j in range(W):
                f = tri_id[b, i, j]
                we = weights[b, i, j]
                if f < 0 or we <= 0.0:
                    continue
                b0, b1, b2 = bary[b, i, j, 0], bary[b, i, j, 1], bary[b, i, j, 2]
                v0, v1, v2 = faces[f, 0], faces[f, 1], faces[f, 2]
                px = b0 * vertices[v0, 0] + b1 * vertices[v1, 0] + b2 * vertices[v2, 0]
                py = b0 * vertices[v0, 1] + b1 * vertices[v1, 1] + b2 * vertices[v2, 1]
                pz = b0 * vertices[v0, 2] + b1 * vertices[v1, 2] + b2 * vertices[v2, 2]
                dx, dy, dz = cx - px, cy - py, cz - pz
                norm = np.sqrt(dx * dx + dy * dy + dz * dz)
                cos = (face_normals[f, 0] * dx + face_normals[f, 1] * dy
                       + face_normals[f, 2] * dz) / max(norm, 1e-12)
                if cos < min_cos:
                    continue
                out_x[k] = b0 * corner_xy[f, 0, 0] + b1 * corner_xy[f, 1, 0] + b2 * corner_xy[f, 2, 0]
                out_y[k] = b0 * corner_xy[f, 0, 1] + b1 * corner_xy[f, 1, 1] + b2 * corner_xy[f, 2, 1]
                out_w[k] = we * cos**power
                for c in range(3):
                    out_c[k, c] = lut[images[b, i, j, c]]
                out_v[k] = b
                k += 1
        offsets[b] = k  # end of this view's samples (may stop short of the next start)


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """[F, 3] float32 unit face normals (counter-clockwise faces point outward)."""
    v = np.asarray(vertices, np.float64)
    n = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    return (n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)).astype(np.float32)


def pinhole_view(camera: Camera, image: np.ndarray, mask: np.ndarray | None):
    """(pinhole camera, image, mask) with lens distortion removed (unchanged without it)."""
    if not camera.has_distortion:
        return camera, image, mask
    image = camera.undistort_image(image)
    if mask is not None:
        mask = camera.undistort_image(mask.astype(np.uint8), cv2.INTER_NEAREST) > 0
    return camera.undistorted(), image, mask


def rasterize_views(vertices: np.ndarray, faces: np.ndarray, cameras: Sequence[Camera]) -> Fragments:
    """Front-surface fragments of the mesh in every camera (cameras of one image size)."""
    return rasterize(vertices, faces, list(cameras), cull_backfaces=True)


def gather_samples(
    vertices: np.ndarray,
    faces: np.ndarray,
    corner_xy: np.ndarray,
    cameras: Sequence[Camera],
    images: Sequence[np.ndarray],
    masks: Sequence[np.ndarray | None],
    weights: SampleWeights = SampleWeights(),
) -> tuple[Samples, Fragments]:
    """Texture-space samples of every covered, trusted pixel of every view.

    vertices [V, 3] posed world mesh; faces [F, 3]; corner_xy [F, 3, 2] from
    `corner_texel_coords`; cameras with equal image size (pinholes: see `pinhole_view`);
    images [H, W, 3] uint8 sRGB; masks [H, W] bool person masks (None: trust the mesh
    silhouette). Sample colours are in linear light. Returns the samples and the
    fragments they came from.
    """
    if len({(c.width, c.height) for c in cameras}) != 1:
        raise ValueError("gather_samples: cameras differ in image size; call it per size")
    faces = np.ascontiguousarray(faces, np.int32)
    frags = rasterize_views(vertices, faces, cameras)
    person = np.stack([frags.tri_id[b] >= 0 if m is None else np.asarray(m, bool)
                       for b, m in enumerate(masks)])
    w_edge = edge_weights(frags.tri_id, frags.depth, person, edge_px=weights.edge_px,
                          depth_edge=weights.depth_edge)
    counts = (w_edge > 0).reshape(len(cameras), -1).sum(1)
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    starts = offsets.copy()
    total = int(counts.sum())
    x = np.empty(total, np.float32)
    y = np.empty(total, np.float32)
    w = np.empty(total, np.float32)
    color = np.empty((total, 3), np.float32)
    view = np.empty(total, np.int16)
    _gather(frags.tri_id, frags.bary, np.ascontiguousarray(np.stack(images)), w_edge,
            np.ascontiguousarray(corner_xy, np.float32), faces,
            np.ascontiguousarray(vertices, np.float32), face_normals(vertices, faces),
            np.stack([c.center for c in cameras]).astype(np.float32), offsets,
            np.float32(weights.angle_power), np.float32(weights.min_cos), srgb8_to_linear_table(),
            x, y, w, color, view)
    keep = np.concatenate([np.arange(s, e) for s, e in zip(starts, offsets)]) if total else []
    return Samples(x=x[keep], y=y[keep], weight=w[keep], color=color[keep], view=view[keep]), frags

