"""Person masks: copied files, background-plate difference, chroma key, clean-up."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dynahuman_tools.errors import IngestError
from dynahuman_tools.ingest.masks import (
    MaskCleanup,
    background_mask,
    chroma_mask,
    clean_mask,
    find_background_plate,
    hue_saturation_disk,
    read_mask_file,
)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def _person(h: int = 120, w: int = 100) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    body = ((xx - 50) / 18) ** 2 + ((yy - 70) / 40) ** 2 <= 1
    head = (xx - 50) ** 2 + (yy - 22) ** 2 <= 11**2
    arm = (abs(yy - 55) < 4) & (xx > 20) & (xx < 80)
    return body | head | arm


def test_read_mask_file_any_nonzero_is_person(tmp_path):
    truth = _person()
    cv2.imwrite(str(tmp_path / "labels.png"), truth.astype(np.uint8))  # ZJU: 0/1
    cv2.imwrite(str(tmp_path / "parts.png"), truth.astype(np.uint8) * (1 + np.arange(100) % 7))
    rgb = np.zeros(truth.shape + (3,), np.uint8)
    rgb[truth, 2] = 40  # a red-only matte, stored BGR
    cv2.imwrite(str(tmp_path / "rgb.png"), rgb)
    for name in ("labels.png", "parts.png", "rgb.png"):
        np.testing.assert_array_equal(read_mask_file(tmp_path / name), truth)
    with pytest.raises(IngestError, match=r"gone\.png.*mask file not found"):
        read_mask_file(tmp_path / "gone.png")


def test_background_difference_recovers_the_person():
    rng = np.random.default_rng(0)
    truth = _person()
    h, w = truth.shape
    yy, xx = np.mgrid[0:h, 0:w]
    plate = np.stack([xx * 2, yy * 2, np.full_like(xx, 120)], axis=-1).astype(np.uint8)
    frame = plate.copy()
    frame[truth] = (200, 40, 60)
    # A patch of clothing that happens to match the wall: a hole the clean-up must fill.
    hole = ((xx - 50) ** 2 + (yy - 80) ** 2 <= 5**2) & truth
    frame[hole] = plate[hole]
    noisy = lambda img: np.clip(img + rng.normal(0, 4, img.shape), 0, 255).astype(np.uint8)
    frame, plate_seen = noisy(frame), noisy(plate)
    frame[5, 5] = frame[90, 95] = (255, 255, 255)  # isolated hot pixels
    mask = background_mask(frame, plate_seen)
    assert _iou(mask, truth) > 0.97
    assert mask[hole].all() and not mask[5, 5] and not mask[90, 95]
    raw = background_mask(frame, plate_seen, cleanup=MaskCleanup(0, 0, 0.0, 0.0))
    assert not raw[hole].all() and raw[5, 5]  # the clean-up is what fixed them


def test_chroma_key_on_green_and_blue_screens():
    rng = np.random.default_rng(1)
    truth = _person()
    for key, screen in (((0, 255, 0), (30, 200, 40)), ((0, 0, 255), (20, 40, 220))):
        frame = np.empty(truth.shape + (3,), np.uint8)
        frame[:] = screen
        frame = np.clip(frame + rng.normal(0, 6, frame.shape), 0, 255).astype(np.uint8)
        clothes = rng.integers(0, 3, truth.sum())
        frame[truth] = np.array([(180, 30, 30), (250, 220, 200), (40, 40, 40)])[clothes]
        frame[:, :12] = (frame[:, :12] * 0.5).astype(np.uint8)  # a shaded strip of screen
        mask = chroma_mask(frame, key)
        assert _iou(mask, truth) > 0.97, key


def test_hue_saturation_distance_wraps_hue_and_ignores_brightness():
    red, pink_red, dark_red, grey, almost_black = hue_saturation_disk(
        np.array([[(255, 0, 0), (255, 0, 12), (120, 0, 0), (128, 129, 128), (0, 6, 0)]], np.uint8)
    )[0]
    assert np.linalg.norm(red - pink_red) < 0.06  # hue 0 and hue ~357° are neighbours
    assert np.linalg.norm(red - dark_red) < 1e-6  # shading does not change the colour
    assert np.linalg.norm(grey) < 0.01 and np.linalg.norm(almost_black) < 0.2


def test_clean_mask_keeps_large_components_and_large_holes():
    m = np.zeros((100, 100), bool)
    m[10:60, 10:60] = True
    m[80:83, 80:83] = True  # a speck-sized blob (9 px < 5% of 2500)
    m[70:90, 5:25] = True  # a second real piece (400 px, 16% of the largest): kept
    m[20:50, 20:50] = False  # a hole of 900 px, far above 5% of the area: a real gap
    m[55:57, 30:32] = False  # a 4 px hole: filled
    out = clean_mask(m, MaskCleanup(open_px=0, close_px=0))
    assert not out[80:83, 80:83].any() and out[70:90, 5:25].all()
    assert not out[25:45, 25:45].any() and out[55:57, 30:32].all()


def test_find_background_plate(tmp_path):
    (tmp_path / "cam1").mkdir()
    cv2.imwrite(str(tmp_path / "cam0.png"), np.zeros((4, 4, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "cam1" / "000010.jpg"), np.zeros((4, 4, 3), np.uint8))
    assert find_background_plate(tmp_path, "cam0") == tmp_path / "cam0.png"
    assert find_background_plate(tmp_path, "cam1") == tmp_path / "cam1" / "000010.jpg"
    with pytest.raises(IngestError, match=r"no background plate for camera 'cam2'.*Fix: put"):
        find_background_plate(tmp_path, "cam2")
