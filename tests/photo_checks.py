"""Shared check of a synthetic capture: do its GT textures read back what its photos show?"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from dynahuman_tools.camera import Camera
from dynahuman_tools.raster import rasterize
from dynahuman_tools.texture.exr import read_exr


def gt_texture_errors(capture: Path, frame: int, vertices: np.ndarray, faces: np.ndarray,
                      cameras: dict[str, Camera], uv: np.ndarray, face_uv: np.ndarray,
                      select: Callable[[dict[str, np.ndarray], np.ndarray, np.ndarray], np.ndarray] | None = None,
                      ) -> np.ndarray:
    """Per pixel, max over channels of |GT colour texture sampled there − photo|, over the
    interior (mask eroded by one pixel) of the mesh's silhouette in every camera.

    vertices [V,3] / faces [F,3]: the GT mesh of `frame`; uv [U,2] / face_uv [F,3]: the
    body's UV layout. select(layers, x, y) → bool per pixel keeps only some pixels: layers
    are the frame's GT texture EXR layers, x, y [1,N] float32 texel coordinates.
    """
    layers = read_exr(capture / "gt" / "textures" / f"{frame:06d}.exr")
    texture = layers["color"]
    R = texture.shape[0]
    frags = rasterize(vertices, faces, list(cameras.values()), cull_backfaces=True)
    errors = []
    for k, name in enumerate(cameras):
        image = cv2.imread(str(capture / "images" / name / f"{frame:06d}.jpg"))[..., ::-1] / 255.0
        interior = cv2.erode(frags.mask[k].astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        tri, bary = frags.tri_id[k][interior], frags.bary[k][interior]
        t_uv = np.einsum("nk,nkc->nc", bary, uv[face_uv[tri]])
        x = (t_uv[:, 0] * R - 0.5).astype(np.float32)[None]
        y = ((1 - t_uv[:, 1]) * R - 0.5).astype(np.float32)[None]
        error = np.abs(cv2.remap(texture, x, y, cv2.INTER_LINEAR)[0] - image[interior]).max(1)
        errors.append(error if select is None else error[select(layers, x, y)])
    return np.concatenate(errors)
