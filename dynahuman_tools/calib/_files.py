"""File helpers shared by the calibration formats: multi-file atomic writes, image sizes."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import cv2

from dynahuman_tools.errors import CalibrationError
from dynahuman_tools.io import atomic_path

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")

ImageSizes = dict[str, tuple[int, int]]


@contextlib.contextmanager
def atomic_paths(paths: list[Path]) -> Iterator[list[Path]]:
    """Temporary paths for several files, all renamed onto `paths` only if the block succeeds.

    A failure while writing any of them leaves every final file untouched, so a
    two-file calibration (intri + extri) is never left half updated.
    """
    with contextlib.ExitStack() as stack:
        yield [stack.enter_context(atomic_path(p)) for p in paths]


def image_size(path: Path, *, calib_path: Path, camera: str) -> tuple[int, int]:
    """(width, height) of the image at `path`, or a CalibrationError naming the camera."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise CalibrationError(
            f"cannot read image {path} to find the image size", path=calib_path, camera=camera,
            fix="pass the image sizes explicitly (image_sizes={camera: (width, height)})",
        )
    return int(image.shape[1]), int(image.shape[0])


def size_from(
    image_sizes: ImageSizes | None, camera: str, *, calib_path: Path, what: str
) -> tuple[int, int]:
    """The size given for `camera` in `image_sizes`, or a CalibrationError saying why it is needed."""
    if image_sizes is not None and camera in image_sizes:
        w, h = image_sizes[camera]
        return int(w), int(h)
    raise CalibrationError(
        f"no image size: {what}", path=calib_path, camera=camera,
        fix=f"pass image_sizes={{'{camera}': (width, height)}} (CLI: --image-size WxH)",
    )
