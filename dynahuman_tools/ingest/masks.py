"""Person masks: copied from files, from a clean background plate, or from a chroma key.

All functions return [H, W] bool masks (True = person). The two computed methods share
one clean-up (`clean_mask`): morphological opening removes speckle from sensor noise,
closing bridges thin gaps, only components comparable to the largest one are kept (the
person, possibly in a few pieces, not a stray reflection), and small enclosed holes
(clothing that matches the background) are filled.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from dynahuman_tools.errors import IngestError
from dynahuman_tools.ingest.media import IMAGE_EXTS, decode_jpeg, sniff_format

MASK_METHODS = ("copy", "background", "chroma", "none")


@dataclass(frozen=True)
class MaskCleanup:
    """Parameters of `clean_mask` (pixel sizes are for the source resolution).

    Attributes:
        open_px: radius of the opening that removes isolated specks.
        close_px: radius of the closing that bridges small gaps.
        min_component_fraction: keep components at least this fraction of the largest.
        max_hole_fraction: fill enclosed holes up to this fraction of the person's area.
    """

    open_px: int = 1
    close_px: int = 2
    min_component_fraction: float = 0.05
    max_hole_fraction: float = 0.05


def read_mask_file(path: str | Path) -> np.ndarray:
    """A mask image → [H, W] bool; any non-zero value in any channel is the person.

    Accepts 0/255 masks, 0/1 label masks (ZJU-MoCap), multi-label part masks and RGB(A)
    mattes alike. A JPEG mask is decoded strictly (`decode_jpeg`): the grey band libjpeg
    puts in a damaged file would read as person pixels.
    """
    path = Path(path)
    data = np.fromfile(path, dtype=np.uint8) if path.is_file() else None
    if data is None:
        raise IngestError("mask file not found", path=path, fix="check the mask folder of the capture")
    if sniff_format(data[:8].tobytes()) == "jpeg":
        return decode_jpeg(data, path).max(axis=2) > 0
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise IngestError(
            "cannot decode the mask image", path=path, fix="re-export the mask (it is truncated or corrupt)"
        )
    if img.ndim == 3:
        img = img[:, :, :3].max(axis=2)
    return img > 0


def _disk(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def clean_mask(mask: np.ndarray, cleanup: MaskCleanup = MaskCleanup()) -> np.ndarray:
    """Open, close, keep the large components and fill small holes of an [H, W] bool mask."""
    m = mask.astype(np.uint8)
    if cleanup.open_px > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disk(cleanup.open_px))
    if cleanup.close_px > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, _disk(cleanup.close_px))
    m = _keep_large_components(m, cleanup.min_component_fraction)
    return _fill_small_holes(m, cleanup.max_hole_fraction)


def _keep_large_components(m: np.ndarray, min_fraction: float) -> np.ndarray:
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n <= 1:
        return m.astype(bool)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.concatenate([[False], areas >= min_fraction * areas.max()])
    return keep[labels]


def _fill_small_holes(m: np.ndarray, max_fraction: float) -> np.ndarray:
    # Holes are background components that do not touch the image border.
    n, labels, stats, _ = cv2.connectedComponentsWithStats((~m).astype(np.uint8), connectivity=4)
    if n <= 1:
        return m
    h, w = m.shape
    x, y = stats[:, cv2.CC_STAT_LEFT], stats[:, cv2.CC_STAT_TOP]
    bw, bh = stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT]
    inner = (x > 0) & (y > 0) & (x + bw < w) & (y + bh < h)
    small = stats[:, cv2.CC_STAT_AREA] <= max_fraction * max(int(m.sum()), 1)
    fill = inner & small
    fill[0] = False
    return m | fill[labels]


def background_mask(
    image: np.ndarray,
    plate: np.ndarray,
    *,
    threshold: float = 30.0,
    cleanup: MaskCleanup = MaskCleanup(),
) -> np.ndarray:
    """Person mask from the colour distance to a clean background plate.

    Args:
        image: [H, W, 3] uint8 RGB frame.
        plate: [H, W, 3] uint8 RGB frame of the same camera without the person.
        threshold: Euclidean RGB distance (0–441) above which a pixel is the person.
    Returns:
        [H, W] bool.
    """
    if image.shape != plate.shape:
        raise ValueError(f"image {image.shape} and background plate {plate.shape} differ in size")
    diff = image.astype(np.int32) - plate.astype(np.int32)
    dist2 = np.einsum("hwc,hwc->hw", diff, diff)
    return clean_mask(dist2 > threshold * threshold, cleanup)


# Below this value (V of HSV) hue and saturation are mostly sensor noise.
_DARK_V = 0.15


def hue_saturation_disk(rgb: np.ndarray) -> np.ndarray:
    """[..., 3] uint8 RGB → [..., 2] points (c·cos h, c·sin h) of the hue–saturation disk.

    `c` is the saturation, faded out for dark pixels (V < 0.15), whose hue is noise.
    Distances in the disk wrap hue around and ignore brightness, so a screen that is
    shaded or unevenly lit still matches its key colour, while grey, black and white
    clothes sit far from any saturated key.
    """
    rgb = np.asarray(rgb, dtype=np.uint8)
    hsv = cv2.cvtColor(rgb.reshape(-1, 1, 3), cv2.COLOR_RGB2HSV_FULL).reshape(rgb.shape).astype(np.float32)
    h = hsv[..., 0] * np.float32(2 * np.pi / 256.0)
    c = hsv[..., 1] / np.float32(255.0) * np.clip(hsv[..., 2] / np.float32(255.0 * _DARK_V), 0, 1)
    return np.stack([c * np.cos(h), c * np.sin(h)], axis=-1)


def chroma_mask(
    image: np.ndarray,
    key_rgb: tuple[int, int, int] = (0, 255, 0),
    *,
    threshold: float = 0.4,
    cleanup: MaskCleanup = MaskCleanup(),
) -> np.ndarray:
    """Person mask of a green/blue-screen frame: pixels whose hue/saturation is far from the key.

    Args:
        image: [H, W, 3] uint8 RGB.
        key_rgb: the screen colour.
        threshold: distance in the hue–saturation disk (0–2) above which a pixel is the person.
    Returns:
        [H, W] bool.
    """
    key = hue_saturation_disk(np.array(key_rgb, dtype=np.uint8).reshape(1, 1, 3))[0, 0]
    dist = np.linalg.norm(hue_saturation_disk(image) - key, axis=-1)
    return clean_mask(dist > threshold, cleanup)


def find_background_plate(background_dir: str | Path, camera: str) -> Path:
    """The clean plate of `camera` in `background_dir`: `<cam>.<ext>` or the first image of `<cam>/`."""
    root = Path(background_dir)
    for p in sorted(root.glob(f"{camera}.*")):
        if p.suffix.lower() in IMAGE_EXTS:
            return p
    folder = root / camera
    if folder.is_dir():
        images = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTS)
        if images:
            return images[0]
    raise IngestError(
        f"no background plate for camera '{camera}'",
        path=root,
        fix=f"put a frame of the empty scene at {root / camera}.png (or {root / camera}/<any>.png)",
    )

