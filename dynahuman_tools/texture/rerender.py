"""Re-render a textured mesh into cameras (bilinear texture lookup per covered pixel):
the forward model of the embedding, used to judge a texture against held-out photos and
to make synthetic test images."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dynahuman_tools.camera import Camera
from dynahuman_tools.raster import rasterize
from dynahuman_tools.texture.color import linear_to_srgb, srgb_to_linear
from dynahuman_tools.texture.solve import sample_texture


def render_texture(
    texture: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    corner_xy: np.ndarray,
    cameras: Sequence[Camera],
) -> tuple[np.ndarray, np.ndarray]:
    """Images of a mesh with an sRGB [R, R, 3] texture, looked up bilinearly in linear light.

    vertices [V, 3]; faces [F, 3]; corner_xy [F, 3, 2] texel coordinates of the face
    corners; cameras of one image size (pinholes). Returns ([B, H, W, 3] float32 sRGB,
    zero on the background; [B, H, W] bool coverage).
    """
    frags = rasterize(vertices, faces, list(cameras), cull_backfaces=True)
    covered = frags.tri_id >= 0
    tri, bary = frags.tri_id[covered], frags.bary[covered]
    xy = np.einsum("nk,nkc->nc", bary, corner_xy[tri])
    images = np.zeros(covered.shape + (3,), np.float32)
    images[covered] = linear_to_srgb(sample_texture(srgb_to_linear(texture), xy[:, 0], xy[:, 1]))
    return images, covered
