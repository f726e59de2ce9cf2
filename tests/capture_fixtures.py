"""Tiny synthetic captures written in every source layout `dyna ingest` reads.

`render_capture` draws a coloured ellipse (the "person") moving over a textured
background for a few cameras and frames; `write_capture` writes it as one layout
(`LAYOUTS`). Images are PNG (lossless) and videos FFV1 by default, so every layout
ingests to the same pixels.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from dynahuman_tools.calib import (
    write_actorshq,
    write_cameras_json,
    write_colmap,
    write_easymocap,
    write_mvhumanpp,
    write_zju,
)
from dynahuman_tools.camera import Camera, look_at
from dynahuman_tools.dataset.images import write_mask, write_rgb
from dynahuman_tools.ingest.video import write_video

LAYOUTS = ("easymocap", "zju", "colmap", "actorshq", "mvhumanpp", "folders", "folders-video")


@dataclass
class SyntheticCapture:
    """Ground truth of a rendered capture: cameras, images[cam][frame], masks[cam][frame]."""

    cameras: dict[str, Camera]
    images: dict[str, dict[int, np.ndarray]]
    masks: dict[str, dict[int, np.ndarray]]

    @property
    def frames(self) -> list[int]:
        return sorted(next(iter(self.images.values())))


def make_cameras(n: int = 2, width: int = 64, height: int = 48, dist=None) -> dict[str, Camera]:
    """`n` cameras on a 3 m circle around the origin (Z up), looking at 1 m height."""
    cams = {}
    for i in range(n):
        a = 2 * np.pi * i / n + 0.3
        eye = np.array([3 * np.cos(a), 3 * np.sin(a), 1.2 + 0.1 * i])
        cam = look_at(f"cam{i}", eye, np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]),
                      focal=60.0 + 5 * i, width=width, height=height, dist=dist)
        cams[cam.name] = cam
    return cams


def render_capture(
    n_cameras: int = 2, frames=(0, 1, 2), width: int = 64, height: int = 48, dist=None
) -> SyntheticCapture:
    """Images [H, W, 3] uint8 and bool masks of an ellipse moving across each view."""
    cams = make_cameras(n_cameras, width, height, dist)
    yy, xx = np.mgrid[0:height, 0:width]
    images, masks = {}, {}
    for k, name in enumerate(cams):
        images[name], masks[name] = {}, {}
        background = np.stack(
            [(xx * 3 + 40 * k) % 256, (yy * 4) % 256, np.full_like(xx, 90 + 30 * k)], axis=-1
        ).astype(np.uint8)
        for f in frames:
            cx, cy = width * (0.3 + 0.12 * f) + 2 * k, height * 0.5
            mask = ((xx - cx) / (width * 0.15)) ** 2 + ((yy - cy) / (height * 0.35)) ** 2 <= 1
            img = background.copy()
            img[mask] = (220, (60 + 40 * f) % 256, (40 + 50 * k) % 256)
            images[name][f], masks[name][f] = img, mask
    return SyntheticCapture(cams, images, masks)


def _write_frames(
    cap: SyntheticCapture, image_pattern: str | None, mask_pattern: str | None, root: Path
) -> None:
    for cam in cap.cameras:
        for f in cap.frames:
            if image_pattern is not None:
                write_rgb(root / image_pattern.format(cam=cam, frame=f), cap.images[cam][f])
            if mask_pattern is not None:
                write_mask(root / mask_pattern.format(cam=cam, frame=f), cap.masks[cam][f])


def write_capture(
    root: str | Path,
    layout: str,
    capture: SyntheticCapture | None = None,
    *,
    masks: bool = True,
    video_codec: str = "ffv1",
    video_options: dict[str, str] | None = None,
) -> SyntheticCapture:
    """Write `capture` (default: `render_capture()`) under `root` in `layout`; return it.

    `folders` and `folders-video` put the calibration at `root/cameras.json`.
    """
    root = Path(root)
    cap = capture or render_capture()
    if layout == "easymocap":
        write_easymocap(cap.cameras, root / "intri.yml", root / "extri.yml")
        img_pat, mask_pat = "images/{cam}/{frame:06d}.png", "mask/{cam}/{frame:06d}.png"
    elif layout == "zju":
        lists = [[f"{cam}/{f:06d}.png" for cam in cap.cameras] for f in cap.frames]
        write_zju(cap.cameras, root / "annots.npy", lists)
        img_pat, mask_pat = "{cam}/{frame:06d}.png", "mask/{cam}/{frame:06d}.png"
    elif layout == "colmap":
        write_colmap(cap.cameras, root / "sparse" / "0", image_name="{camera}/000000.png")
        img_pat, mask_pat = "images/{cam}/{frame:06d}.png", "masks/{cam}/{frame:06d}.png"
    elif layout == "actorshq":
        write_actorshq(cap.cameras, root / "calibration.csv")
        img_pat, mask_pat = "rgbs/{cam}/{cam}_rgb{frame:06d}.png", "masks/{cam}/{cam}_mask{frame:06d}.png"
    elif layout == "mvhumanpp":
        write_mvhumanpp(cap.cameras, root)
        img_pat, mask_pat = "images/{cam}/{frame:04d}.png", "masks/{cam}/{frame:04d}.png"
        for cam in cap.cameras:  # the selected A-pose image is not a frame of the sequence
            write_rgb(root / "images" / cam / "A-2045.png", cap.images[cam][cap.frames[0]])
    elif layout in ("folders", "folders-video"):
        write_cameras_json(cap.cameras, root / "cameras.json")
        img_pat, mask_pat = "{cam}/{frame:06d}.png", "masks/{cam}/{frame:06d}.png"
    else:
        raise ValueError(f"unknown layout {layout!r}; known: {LAYOUTS}")
    if layout == "folders-video":
        ext = ".mkv" if video_codec == "ffv1" else ".mp4"
        for cam in cap.cameras:
            frames = [cap.images[cam][f] for f in cap.frames]
            write_video(root / f"{cam}{ext}", frames, codec=video_codec, options=video_options)
        img_pat = None
    _write_frames(cap, img_pat, mask_pat if masks else None, root)
    return cap


def ingest_format(layout: str) -> str:
    """The `--format` name that reads `layout`."""
    return "folders" if layout == "folders-video" else layout


def draw_index(index: int, width: int = 64, height: int = 48) -> np.ndarray:
    """[H, W, 3] uint8 frame with `index` drawn as 8 black/white vertical bars (bit b = bar b)."""
    img = np.zeros((height, width, 3), np.uint8)
    bar = width // 8
    for b in range(8):
        if (index >> b) & 1:
            img[:, b * bar:(b + 1) * bar] = 255
    cv2.putText(img, str(index), (2, height - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (128, 0, 0), 1)
    return img


def read_index(img: np.ndarray) -> int:
    """The index `draw_index` drew, robust to lossy compression (bars are thresholded)."""
    bar = img.shape[1] // 8
    top = img[: img.shape[0] // 2]
    return sum(1 << b for b in range(8) if top[:, b * bar:(b + 1) * bar, 1].mean() > 127)
