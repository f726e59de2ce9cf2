"""Render one frame of the synthetic capture: RGB and masks for every camera.

Per covered pixel the renderer interpolates (barycentrically, as the texel map does for
texels) the UV coordinate and the posed vertex normal of the displaced mesh, reads the
subject's albedo bilinearly from an atlas baked from its solid texture (`AlbedoAtlas`),
and shades it with the fixed lights. With supersampling (`ssaa` > 1) the radiance is averaged in linear space
over ssaa² samples per pixel; the mask is always the silhouette at pixel centres. Cameras
with distortion are rendered as their undistorted pinhole and warped (RGB bilinear, mask
nearest) into the distorted image.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from dynahuman_tools.body.texel_map import TexelMap
from dynahuman_tools.camera import Camera
from dynahuman_tools.raster import rasterize
from dynahuman_tools.synth.garments import Subject
from dynahuman_tools.synth.shading import encode_srgb8, shade


@dataclass
class AlbedoAtlas:
    """The subject's linear albedo baked into UV space for rendering.

    image: [R, R, 3] float32, defined on the texel map's `valid` texels (the dilation ring
    keeps bilinear reads at chart borders inside the chart's colours); corner_uv: [F, 3, 2]
    float32 texel coordinates (x = u·R − 0.5, y = (1 − v)·R − 0.5) of each face corner.
    """

    image: np.ndarray
    corner_uv: np.ndarray

    @classmethod
    def bake(cls, subject: Subject, tmap: TexelMap, rest: np.ndarray, parts: np.ndarray,
             uv: np.ndarray, face_uv: np.ndarray) -> AlbedoAtlas:
        """Evaluate `subject.albedo` at every valid texel of `tmap` (rest [V,3], parts [V,G])."""
        R = tmap.resolution
        valid = tmap.valid
        image = np.zeros((R, R, 3), np.float32)
        image[valid] = subject.albedo(tmap.interpolate(rest)[valid],
                                      tmap.interpolate(parts.astype(np.float64))[valid])
        xy = np.stack([uv[:, 0] * R - 0.5, (1.0 - uv[:, 1]) * R - 0.5], -1)
        return cls(image=image, corner_uv=xy[face_uv].astype(np.float32))

    def sample(self, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """[N] triangle ids, [N, 3] barycentrics → [N, 3] bilinear albedo."""
        xy = np.einsum("nk,nkc->nc", bary, self.corner_uv[tri])
        n = len(xy)
        width = 4096
        pad = (-n) % width
        maps = np.concatenate([xy, np.zeros((pad, 2), np.float32)]).reshape(-1, width, 2)
        out = cv2.remap(self.image, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        return out.reshape(-1, 3)[:n]


@dataclass
class FrameImages:
    rgb: np.ndarray  # [C, H, W, 3] uint8 sRGB
    mask: np.ndarray  # [C, H, W] uint8, 255 = person


def surface_radiance(atlas: AlbedoAtlas, faces: np.ndarray, normals: np.ndarray,
                     tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """[N, 3] linear radiance at surface samples (triangle ids [N], barycentrics [N, 3]);
    normals [V, 3] are the posed vertex normals (float32)."""
    n = np.einsum("nk,nkc->nc", bary, normals[faces[tri]])
    return shade(atlas.sample(tri, bary), n)


def undistortion_maps(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """For every pixel of the distorted image, where it lies in `camera.undistorted()`."""
    rows, cols = np.mgrid[0:camera.height, 0:camera.width]
    pix = np.stack([cols.ravel(), rows.ravel()], 1).astype(np.float64)
    und = camera.undistort_points(pix).astype(np.float32)
    return (und[:, 0].reshape(camera.height, camera.width),
            und[:, 1].reshape(camera.height, camera.width))


def render_frame(
    atlas: AlbedoAtlas,
    faces: np.ndarray,
    vertices: np.ndarray,
    normals: np.ndarray,
    cameras: Sequence[Camera],
    backgrounds: np.ndarray,
    *,
    ssaa: int = 1,
    warp_maps: Sequence[tuple[np.ndarray, np.ndarray] | None] | None = None,
) -> FrameImages:
    """RGB + masks of one posed mesh ([V, 3] vertices, [V, 3] normals) in every camera.

    backgrounds: [C, H, W, 3] linear float32 backgrounds; warp_maps: per camera
    the output of `undistortion_maps` (None for a camera without distortion).
    """
    pinholes = [c.undistorted() for c in cameras]
    W, H = cameras[0].width, cameras[0].height
    frags = rasterize(vertices, faces, pinholes, cull_backfaces=True)
    mask = frags.mask.astype(np.uint8) * 255
    if ssaa > 1:
        frags = rasterize(vertices, faces, [c.resized(W * ssaa, H * ssaa) for c in pinholes],
                          cull_backfaces=True)
    covered = frags.tri_id >= 0
    radiance = np.zeros(frags.tri_id.shape + (3,), np.float32)
    radiance[covered] = surface_radiance(atlas, faces, normals.astype(np.float32),
                                         frags.tri_id[covered], frags.bary[covered])
    coverage = covered.astype(np.float32)
    if ssaa > 1:
        shape = (len(cameras), H, ssaa, W, ssaa)
        radiance = radiance.reshape(shape + (3,)).mean(axis=(2, 4))
        coverage = coverage.reshape(shape).mean(axis=(2, 4))
    linear = radiance + (1.0 - coverage)[..., None] * backgrounds
    for i, maps in enumerate(warp_maps or [None] * len(cameras)):
        if maps is not None:
            linear[i] = cv2.remap(linear[i], *maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            mask[i] = cv2.remap(mask[i], *maps, cv2.INTER_NEAREST, borderValue=0)
    return FrameImages(rgb=encode_srgb8(linear), mask=mask)
