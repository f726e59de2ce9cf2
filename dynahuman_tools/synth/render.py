"""Render one frame of the synthetic capture: RGB and masks for every camera.

Shading happens in texture space (`synth.wrinkles`: the lights are fixed in the world and
Lambertian, so a surface point's radiance does not depend on the view): per frame the
capture builds a *radiance atlas*, and per pixel sample the renderer interpolates
(barycentrically, as the texel map does for texels) the UV coordinate on the displaced
mesh and reads that atlas bilinearly (`UVAtlas.sample`). With supersampling (`ssaa` > 1)
the scene is sampled on a grid ssaa times denser whose every ssaa-th sample is a pixel
centre, and each pixel is the tent-filtered (one pixel on each side) linear radiance and
coverage of the samples around its centre: the images are anti-aliased, and the mask, the
silhouette at pixel centres, comes from the same rasterization. Cameras with distortion
are rendered as their undistorted pinhole and warped (RGB bilinear, mask nearest) into the
distorted image.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import cv2
import numba
import numpy as np

from dynahuman_tools.body.texel_map import TexelMap
from dynahuman_tools.camera import Camera
from dynahuman_tools.raster import Fragments, rasterize
from dynahuman_tools.synth.garments import Subject
from dynahuman_tools.synth.shading import encode_srgb8


def corner_texel_xy(uv: np.ndarray, face_uv: np.ndarray, resolution: int) -> np.ndarray:
    """[F, 3, 2] float32 texel coordinates (x = u·R − 0.5, y = (1 − v)·R − 0.5) of each
    face corner."""
    xy = np.stack([uv[:, 0] * resolution - 0.5, (1.0 - uv[:, 1]) * resolution - 0.5], -1)
    return xy[face_uv].astype(np.float32)


@dataclass
class UVAtlas:
    """An image in the body's UV layout, sampled at surface points.

    image: [R, R, C] float32, defined on the texel map's `valid` texels (the dilation ring
    keeps bilinear reads at chart borders inside the chart's values); corner_uv: [F, 3, 2]
    float32 texel coordinates of each face corner (`corner_texel_xy`).
    """

    image: np.ndarray
    corner_uv: np.ndarray

    @classmethod
    def bake(cls, subject: Subject, tmap: TexelMap, rest: np.ndarray, parts: np.ndarray,
             uv: np.ndarray, face_uv: np.ndarray) -> UVAtlas:
        """The linear albedo: `subject.albedo` at every valid texel of `tmap` (rest [V,3],
        parts [V,G])."""
        R = tmap.resolution
        valid = tmap.valid
        image = np.zeros((R, R, 3), np.float32)
        image[valid] = subject.albedo(tmap.interpolate(rest)[valid],
                                      tmap.interpolate(parts.astype(np.float64))[valid])
        return cls(image=image, corner_uv=corner_texel_xy(uv, face_uv, R))

    def sample(self, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """[N] triangle ids, [N, 3] barycentrics → [N, C] bilinear image values."""
        corners = self.corner_uv[tri]
        xy = (bary[:, 0, None] * corners[:, 0] + bary[:, 1, None] * corners[:, 1]
              + bary[:, 2, None] * corners[:, 2]).astype(np.float32)
        n = len(xy)
        width = 4096
        pad = (-n) % width
        maps = np.concatenate([xy, np.zeros((pad, 2), np.float32)]).reshape(-1, width, 2)
        out = cv2.remap(self.image, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        channels = self.image.shape[2] if self.image.ndim == 3 else 1
        return out.reshape(-1, channels)[:n]


AlbedoAtlas = UVAtlas  # the name `avatardyn_models.dynamize.virtual_dome` samples textures by


@dataclass
class FrameImages:
    rgb: np.ndarray  # [C, H, W, 3] uint8 sRGB
    mask: np.ndarray  # [C, H, W] uint8, 255 = person


def undistortion_maps(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """For every pixel of the distorted image, where it lies in `camera.undistorted()`."""
    rows, cols = np.mgrid[0:camera.height, 0:camera.width]
    pix = np.stack([cols.ravel(), rows.ravel()], 1).astype(np.float64)
    und = camera.undistort_points(pix).astype(np.float32)
    return (und[:, 0].reshape(camera.height, camera.width),
            und[:, 1].reshape(camera.height, camera.width))


@numba.njit(cache=True, parallel=True, fastmath=False)
def _filter_samples(ids, bary, corner_xy, atlas, kernel, ssaa, out):
    """out[b, i, j] += Σ tent weight × (bilinear atlas radiance RGB, 1) over the covered
    samples around pixel (i, j)'s centre, sample (ssaa·i, ssaa·j); one view per thread.

    ids/bary: [B, sH, sW] / [B, sH, sW, 3] fragments of the sample grid; corner_xy:
    [F, 3, 2] texel coordinates; atlas: [R, R, 3]; kernel: `tent_kernel(ssaa)`;
    out: [B, H, W, 4] zeros. Texel reads clamp at the atlas border.
    """
    n_views, n_rows, n_cols = ids.shape
    height, width = out.shape[1], out.shape[2]
    size = atlas.shape[0]
    reach = ssaa - 1
    for b in numba.prange(n_views):
        for sy in range(n_rows):
            i_lo, i_hi = max(0, -((reach - sy) // ssaa)), min(height - 1, (sy + reach) // ssaa)
            for sx in range(n_cols):
                f = ids[b, sy, sx]
                if f < 0:
                    continue
                w0, w1, w2 = bary[b, sy, sx, 0], bary[b, sy, sx, 1], bary[b, sy, sx, 2]
                x = w0 * corner_xy[f, 0, 0] + w1 * corner_xy[f, 1, 0] + w2 * corner_xy[f, 2, 0]
                y = w0 * corner_xy[f, 0, 1] + w1 * corner_xy[f, 1, 1] + w2 * corner_xy[f, 2, 1]
                x0, y0 = int(np.floor(x)), int(np.floor(y))
                fx, fy = x - x0, y - y0
                xa, xb = min(max(x0, 0), size - 1), min(max(x0 + 1, 0), size - 1)
                ya, yb = min(max(y0, 0), size - 1), min(max(y0 + 1, 0), size - 1)
                j_lo, j_hi = max(0, -((reach - sx) // ssaa)), min(width - 1, (sx + reach) // ssaa)
                w00, w01, w10, w11 = (1 - fy) * (1 - fx), (1 - fy) * fx, fy * (1 - fx), fy * fx
                red = (w00 * atlas[ya, xa, 0] + w01 * atlas[ya, xb, 0]
                       + w10 * atlas[yb, xa, 0] + w11 * atlas[yb, xb, 0])
                green = (w00 * atlas[ya, xa, 1] + w01 * atlas[ya, xb, 1]
                         + w10 * atlas[yb, xa, 1] + w11 * atlas[yb, xb, 1])
                blue = (w00 * atlas[ya, xa, 2] + w01 * atlas[ya, xb, 2]
                        + w10 * atlas[yb, xa, 2] + w11 * atlas[yb, xb, 2])
                for i in range(i_lo, i_hi + 1):
                    wy = kernel[sy - ssaa * i + reach]
                    for j in range(j_lo, j_hi + 1):
                        w = wy * kernel[sx - ssaa * j + reach]
                        out[b, i, j, 0] += w * red
                        out[b, i, j, 1] += w * green
                        out[b, i, j, 2] += w * blue
                        out[b, i, j, 3] += w


def sample_grid(camera: Camera, ssaa: int) -> Camera:
    """The pinhole `camera` sampled `ssaa` times more densely, aligned so that sample
    (ssaa·x, ssaa·y) is pixel (x, y)'s centre: K scaled by ssaa (not `Camera.resized`,
    which keeps pixel *areas* aligned). For a power of two the scaling is exact in floating
    point, so the centre samples cover exactly the pixels the camera itself covers."""
    K = camera.K.copy()
    K[:2] *= ssaa
    return replace(camera, K=K, width=camera.width * ssaa, height=camera.height * ssaa)


def tent_kernel(ssaa: int) -> np.ndarray:
    """[2·ssaa − 1] float32 weights of a triangle filter one pixel wide on each side."""
    w = ssaa - np.abs(np.arange(1 - ssaa, ssaa, dtype=np.float32))
    return w / w.sum()


def sample_buffers(cameras: Sequence[Camera], ssaa: int) -> Fragments:
    """Uninitialised fragments of the cameras' `sample_grid`s, for `render_frame`."""
    shape = (len(cameras), cameras[0].height * ssaa, cameras[0].width * ssaa)
    return Fragments(tri_id=np.empty(shape, np.int32), bary=np.empty(shape + (3,), np.float32),
                     depth=np.empty(shape, np.float32))


def render_frame(
    radiance_atlas: UVAtlas,
    faces: np.ndarray,
    vertices: np.ndarray,
    cameras: Sequence[Camera],
    backgrounds: np.ndarray,
    *,
    ssaa: int = 1,
    warp_maps: Sequence[tuple[np.ndarray, np.ndarray] | None] | None = None,
    fragments: Fragments | None = None,
) -> FrameImages:
    """RGB + masks of one posed mesh ([V, 3] vertices) in every camera.

    radiance_atlas: the frame's linear radiance atlas ([R, R, 3]); backgrounds: [C, H, W, 3]
    linear float32 backgrounds; warp_maps: per camera the output of `undistortion_maps`
    (None for a camera without distortion); fragments: `sample_buffers` to rasterize into
    (a sequence reuses one and saves the page faults of ~200 MB of fresh memory a frame).
    """
    frags = rasterize(vertices, faces, [sample_grid(c.undistorted(), ssaa) for c in cameras],
                      cull_backfaces=True, out=fragments)
    mask = (frags.tri_id[:, ::ssaa, ::ssaa] >= 0).astype(np.uint8) * 255
    H, W = cameras[0].height, cameras[0].width
    filtered = np.zeros((len(cameras), H, W, 4), np.float32)
    _filter_samples(frags.tri_id, frags.bary, radiance_atlas.corner_uv, radiance_atlas.image,
                    tent_kernel(ssaa), ssaa, filtered)
    linear = filtered[..., :3] + (1.0 - filtered[..., 3:]) * backgrounds
    for i, maps in enumerate(warp_maps or [None] * len(cameras)):
        if maps is not None:
            linear[i] = cv2.remap(linear[i], *maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            mask[i] = cv2.remap(mask[i], *maps, cv2.INTER_NEAREST, borderValue=0)
    return FrameImages(rgb=encode_srgb8(linear), mask=mask)
