"""Contact sheet: every view of one frame in a labelled grid, to see a capture at a glance."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from dynahuman_tools.io import write_bytes


def contact_sheet(images: Sequence[np.ndarray], labels: Sequence[str], *, tile: int = 256) -> np.ndarray:
    """[H, W, 3] uint8 RGB grid of `images` (each [h, w, 3] uint8 RGB) scaled to `tile` px
    high, with each label drawn in its tile's top-left corner."""
    cols = int(np.ceil(np.sqrt(len(images))))
    rows = int(np.ceil(len(images) / cols))
    h, w = images[0].shape[:2]
    tw = round(w * tile / h)
    sheet = np.full((rows * tile, cols * tw, 3), 24, np.uint8)
    scale = tile / 320
    for k, (img, label) in enumerate(zip(images, labels)):
        r, c = divmod(k, cols)
        small = cv2.resize(img, (tw, tile), interpolation=cv2.INTER_AREA)
        font, size = cv2.FONT_HERSHEY_SIMPLEX, 0.6 * scale
        (w, h), base = cv2.getTextSize(label, font, size, 1)
        cv2.rectangle(small, (0, 0), (w + 10, h + base + 8), (0, 0, 0), thickness=-1)
        cv2.putText(small, label, (5, h + 4), font, size, (255, 255, 255), 1, cv2.LINE_AA)
        sheet[r * tile:(r + 1) * tile, c * tw:(c + 1) * tw] = small
    return sheet


def write_contact_sheet(path: str | Path, images: Sequence[np.ndarray], labels: Sequence[str]) -> None:
    """Write `contact_sheet(images, labels)` as a PNG, atomically."""
    ok, buf = cv2.imencode(".png", cv2.cvtColor(contact_sheet(images, labels), cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError(f"could not encode the contact sheet for {path}")
    write_bytes(path, buf.tobytes())
