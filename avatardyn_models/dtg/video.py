"""mp4 previews of texture videos (generated beside ground truth), written with PyAV."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from dynahuman_tools.io import atomic_path


def to_uint8(video: torch.Tensor, size: int | None = None) -> np.ndarray:
    """[T,3,R,R] sRGB in [0,1] → [T,S,S,3] uint8 (nearest-neighbour upscaled to `size`)."""
    x = video.detach().float().clamp(0, 1)
    if size is not None and size != x.shape[-1]:
        x = torch.nn.functional.interpolate(x, size=(size, size), mode="nearest")
    return (x.permute(0, 2, 3, 1).numpy() * 255 + 0.5).astype(np.uint8)


def write_mp4(path: str | Path, frames: np.ndarray, fps: float = 30.0) -> Path:
    """[T,H,W,3] uint8 RGB (H, W even) → H.264 mp4, atomically."""
    import av  # here, not at the top: the Wan step benchmark runs on GPU machines without PyAV

    path = Path(path)
    with atomic_path(path) as tmp:
        with av.open(str(tmp), mode="w") as container:
            stream = container.add_stream("libx264", rate=int(round(fps)))
            stream.height, stream.width = frames.shape[1:3]
            stream.pix_fmt = "yuv420p"
            for image in frames:
                for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                    container.mux(packet)
            for packet in stream.encode():
                container.mux(packet)
    return path


def write_comparison(path: str | Path, generated: torch.Tensor, reference: torch.Tensor,
                     fps: float = 30.0, size: int = 256) -> Path:
    """Generated | reference side by side, [T,3,R,R] each."""
    return write_mp4(path, np.concatenate([to_uint8(generated, size), to_uint8(reference, size)], 2), fps)
