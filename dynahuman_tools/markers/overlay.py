"""Overlay images: 2D detections (dots), reprojected 3D markers (crosses), skeleton lines."""

from __future__ import annotations

import cv2
import numpy as np

from dynahuman_tools.camera import Camera
from dynahuman_tools.markers.layouts import Layout

DETECTION_BGR = (0, 200, 255)  # amber dots
MARKER_BGR = (255, 80, 0)  # blue crosses and bones


def draw_overlay(
    image_rgb: np.ndarray, camera: Camera, keypoints: np.ndarray, markers: np.ndarray, layout: Layout
) -> np.ndarray:
    """[H, W, 3] RGB + [K, 3] detections (x, y, c) + [K, 4] markers → [H, W, 3] BGR overlay.

    Dots are sized by detection confidence; markers with confidence 0 are not drawn.
    """
    out = cv2.cvtColor(np.ascontiguousarray(image_rgb), cv2.COLOR_RGB2BGR)
    size = max(2, round(max(out.shape[:2]) / 160))
    visible = (markers[:, 3] > 0) & (camera.depth(markers[:, :3]) > 0)
    uv = camera.project(markers[:, :3])
    # Integer drawing with 4 fractional bits keeps sub-pixel positions (pixel centres at integers).
    fixed = lambda p: tuple(round(float(v) * 16) for v in p)
    for a, b in layout.bones():
        if visible[a] and visible[b]:
            cv2.line(out, fixed(uv[a]), fixed(uv[b]), MARKER_BGR, 1, cv2.LINE_AA, shift=4)
    for k in np.flatnonzero(keypoints[:, 2] > 0):
        radius = max(1.0, size * float(np.clip(keypoints[k, 2], 0.2, 1.0)))
        cv2.circle(out, fixed(keypoints[k, :2]), int(radius * 16), DETECTION_BGR, -1, cv2.LINE_AA, shift=4)
    for k in np.flatnonzero(visible):
        cv2.drawMarker(out, tuple(round(float(v)) for v in uv[k]), MARKER_BGR, cv2.MARKER_CROSS,
                       2 * size + 2, 1, cv2.LINE_AA)
    return out
