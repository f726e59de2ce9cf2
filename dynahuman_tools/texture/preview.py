"""Previews of a texture video: a PNG strip over time and an mp4 (colour | normal).

    textures/preview.png   up to 8 evenly spaced frames: colour above, normal below
    textures/preview.mp4   every frame, colour and normal side by side (H.264, PyAV)
"""

from __future__ import annotations

from pathlib import Path

import av
import cv2
import numpy as np

from dynahuman_tools.io import atomic_path, write_bytes
from dynahuman_tools.texture.exr import read_exr

STRIP_FRAMES = 8
TILE = 128


def preview_image(layers: dict[str, np.ndarray]) -> np.ndarray:
    """[R, 2R, 3] uint8 RGB: sRGB colour beside the normal map mapped to 0.5 + 0.5·n."""
    color = np.clip(layers["color"], 0.0, 1.0)
    normal = np.where(np.any(layers["normal"] != 0, -1, keepdims=True),
                      0.5 + 0.5 * layers["normal"], 0.0)
    return (np.concatenate([color, np.clip(normal, 0.0, 1.0)], 1) * 255 + 0.5).astype(np.uint8)


def write_strip(path: Path, folder: Path, frames: list[int]) -> Path:
    """PNG strip of up to `STRIP_FRAMES` evenly spaced frames (colour row, normal row)."""
    pick = np.unique(np.linspace(0, len(frames) - 1, min(STRIP_FRAMES, len(frames))).round().astype(int))
    columns = []
    for k in pick:
        image = preview_image(read_exr(folder / f"{frames[k]:06d}.exr", ("color", "normal")))
        R = image.shape[0]
        color, normal = image[:, :R], image[:, R:]
        tile = np.concatenate([color, normal], 0)
        tile = cv2.resize(tile, (TILE, 2 * TILE), interpolation=cv2.INTER_AREA)
        cv2.putText(tile, str(frames[k]), (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
        columns.append(tile)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(np.concatenate(columns, 1), cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError("OpenCV could not encode the preview strip")
    write_bytes(path, buf.tobytes())
    return path


def write_video(path: Path, folder: Path, frames: list[int], fps: float = 30.0) -> Path:
    """H.264 mp4 of every frame (colour | normal), written atomically."""
    with atomic_path(path) as tmp:
        with av.open(str(tmp), "w") as container:
            stream = None
            for frame in frames:
                image = preview_image(read_exr(folder / f"{frame:06d}.exr", ("color", "normal")))
                if stream is None:
                    stream = container.add_stream("libx264", rate=round(fps))
                    stream.height, stream.width = image.shape[0] - image.shape[0] % 2, image.shape[1] - image.shape[1] % 2
                    stream.pix_fmt = "yuv420p"
                    stream.options = {"crf": "18"}
                image = np.ascontiguousarray(image[: stream.height, : stream.width])
                for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                    container.mux(packet)
            for packet in stream.encode():
                container.mux(packet)
    return path


def write_previews(folder: str | Path, frames: list[int], fps: float = 30.0) -> list[Path]:
    """`preview.png` and `preview.mp4` in the texture folder."""
    folder = Path(folder)
    return [write_strip(folder / "preview.png", folder, frames),
            write_video(folder / "preview.mp4", folder, frames, fps)]
