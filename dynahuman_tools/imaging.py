"""Small image operations shared by stages."""

from __future__ import annotations

import cv2
import numpy as np

_ROW = 4096  # cv2.remap maps must stay below 32767 columns: sample in rows of this length


def sample_bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup of an [H, W] or [H, W, C] image at [N, 2] pixel coordinates (x, y).

    Pixel centres sit at integer coordinates; lookups past the border repeat the edge.
    Returns [N] or [N, C] in the image's dtype.
    """
    n = len(uv)
    rows = max(1, -(-n // _ROW))
    pad = rows * _ROW - n
    u = np.pad(uv[:, 0].astype(np.float32), (0, pad)).reshape(rows, _ROW)
    v = np.pad(uv[:, 1].astype(np.float32), (0, pad)).reshape(rows, _ROW)
    out = cv2.remap(image, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(rows * _ROW, *image.shape[2:])[:n]


def inside_image(uv: np.ndarray, width: int, height: int) -> np.ndarray:
    """[N] bool: pixel coordinates within the image (half a pixel past the centres)."""
    return (uv[:, 0] >= -0.5) & (uv[:, 0] <= width - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= height - 0.5)


def write_rgb_png(path, rgb: np.ndarray) -> None:
    """Write [H,W,3] uint8 RGB as a PNG, atomically (RuntimeError if OpenCV cannot encode it)."""
    import cv2

    from dynahuman_tools.io import write_bytes

    ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError(f"OpenCV could not encode {path}")
    write_bytes(path, buf.tobytes())
