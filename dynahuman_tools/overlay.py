"""Fitted meshes drawn over the photos: `<stage>/overlay/<cam>/%06d.jpg` (track, deform).

The mesh is rasterized into the camera (pinhole: lens distortion is ignored, which on
typical captures moves the drawing by well under a pixel near the image centre), shaded
by the angle between its normal and the viewing ray, blended over the photo, and its
silhouette outlined, so both fit and misfit are visible.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from dynahuman_tools.body.uv_maps import vertex_normals
from dynahuman_tools.camera import Camera
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import StageError
from dynahuman_tools.io import write_bytes
from dynahuman_tools.raster import interpolate, rasterize

MESH_COLOR = np.array([90.0, 200.0, 255.0])  # RGB


def draw_mesh_overlay(image: np.ndarray, camera: Camera, vertices: np.ndarray, faces: np.ndarray,
                      opacity: float = 0.6) -> np.ndarray:
    """[H, W, 3] uint8 RGB photo, posed mesh `vertices` [V, 3] / `faces` [F, 3] → RGB overlay."""
    fragments = rasterize(vertices.astype(np.float32), faces, [camera], cull_backfaces=True)
    covered = fragments.mask[0]
    normals = vertex_normals(torch.as_tensor(vertices, dtype=torch.float32)[None],
                             torch.as_tensor(faces))[0].numpy()
    normal = interpolate(fragments, faces, normals)[0]
    points = interpolate(fragments, faces, vertices.astype(np.float32))[0]
    view = camera.center[None, None] - points
    view /= np.maximum(np.linalg.norm(view, axis=-1, keepdims=True), 1e-9)
    shade = np.clip((normal * view).sum(-1) / np.maximum(np.linalg.norm(normal, axis=-1), 1e-9), 0, 1)
    mesh = (0.25 + 0.75 * shade[..., None]) * MESH_COLOR
    out = image.astype(np.float32)
    out[covered] = (1 - opacity) * out[covered] + opacity * mesh[covered]
    edges = cv2.morphologyEx(covered.astype(np.uint8), cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8))
    out[edges > 0] = (255.0, 255.0, 255.0)
    return np.clip(out, 0, 255).astype(np.uint8)


def write_overlays(dataset: Dataset, frames: list[int], vertices: np.ndarray, faces: np.ndarray,
                   cameras: list[str] | None = None, stage: str = "deform") -> list[Path]:
    """JPEGs `<stage>/overlay/<cam>/%06d.jpg` of `vertices` [F, V, 3] (one per frame) over the
    images of `cameras` (default all)."""
    names = dataset.camera_names
    chosen = names if cameras is None else cameras
    unknown = sorted(set(chosen) - set(names))
    if unknown:
        raise StageError(f"--overlay-cameras {unknown} are not in the dataset ({', '.join(names)})",
                         path=dataset.root, fix="pick cameras listed by `dyna info`")
    written = []
    for frame, verts in zip(frames, vertices):
        for cam in chosen:
            image = draw_mesh_overlay(dataset.read_image(cam, frame), dataset.cameras[cam], verts, faces)
            bgr = cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
            written.append(write_overlay_image(dataset, stage, cam, frame, bgr))
    return written


def write_overlay_image(dataset: Dataset, stage: str, cam: str, frame: int, bgr: np.ndarray) -> Path:
    """Atomically write a [H, W, 3] BGR overlay as `<stage>/overlay/<cam>/%06d.jpg`."""
    ok, jpg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 90])
    if not ok:
        raise StageError(f"OpenCV could not encode the overlay of {cam} frame {frame}",
                         path=dataset.root, fix="check the image files of that camera")
    path = dataset.stage_dir(stage) / "overlay" / cam / f"{frame:06d}.jpg"
    write_bytes(path, jpg.tobytes())
    return path
