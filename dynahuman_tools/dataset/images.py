"""Image and mask files of a dataset: sRGB uint8 RGB images, uint8 masks (255 = person).

OpenCV reads and writes BGR; everything here speaks RGB. Writes are atomic.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from dynahuman_tools.errors import DatasetError
from dynahuman_tools.io import atomic_path

IMAGE_EXTS = (".jpg", ".png")


def _decode(path: Path, flags: int) -> np.ndarray:
    path = Path(path)
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        raise DatasetError("file not found", path=path, fix="re-run `dyna ingest`") from None
    image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise DatasetError(
            f"cannot decode the image ({data.size} bytes): the file is truncated or corrupt",
            path=path,
            fix="re-run `dyna ingest` to rewrite it (a killed copy can leave this)",
        )
    return image


def read_rgb(path: str | Path) -> np.ndarray:
    """[H, W, 3] uint8 RGB from a JPEG/PNG (grey images are expanded, alpha dropped)."""
    return cv2.cvtColor(_decode(path, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def read_mask(path: str | Path) -> np.ndarray:
    """[H, W] bool, True where the stored value is >= 128."""
    return _decode(path, cv2.IMREAD_GRAYSCALE) >= 128


def write_rgb(path: str | Path, rgb: np.ndarray, quality: int = 95) -> None:
    """Atomically write [H, W, 3] uint8 RGB as JPEG (`quality`) or PNG, by `path`'s suffix."""
    path, rgb = Path(path), np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(
            f"{path}: expected a uint8 [H, W, 3] RGB image, got {rgb.dtype} {rgb.shape}"
        )
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if path.suffix == ".jpg" else []
    _encode(path, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)


def write_mask(path: str | Path, mask: np.ndarray) -> None:
    """Atomically write an [H, W] bool (or 0/255 uint8) mask as a uint8 PNG, 255 = person."""
    path, mask = Path(path), np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"{path}: expected an [H, W] mask, got shape {mask.shape}")
    on = mask if mask.dtype == bool else mask >= 128
    _encode(path, on.astype(np.uint8) * 255, [])


def _encode(path: Path, image: np.ndarray, params: list[int]) -> None:
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), image, params):
            raise DatasetError(
                "OpenCV could not write the image",
                path=path,
                fix="check free disk space and permissions",
            )
