"""MVHumanNet++ cameras: `<capture>/cameras/<cam>/camera.npz`.

Keys: `intrinsic` 3x3 (pixels, OpenCV), `extrinsic` 3x4 (or 4x4) world→camera `[R | t]`
in meters (tools converting MVHumanNet++ to other multi-view formats copy its R, T
straight into world→camera K R T layouts), optional `dist` (OpenCV order). No image
size is stored: it comes from `image_sizes` or the first image of the camera found in
a `<capture>/<folder>/<cam>/` or `<capture>/<cam>/` image folder.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dynahuman_tools.calib._files import IMAGE_SUFFIXES, ImageSizes, image_size, size_from
from dynahuman_tools.calib.validate import array_of_shape, validate_cameras
from dynahuman_tools.camera import Camera
from dynahuman_tools.errors import CalibrationError
from dynahuman_tools.io import read_npz, write_npz


def cameras_folder(path: str | Path) -> Path:
    """The `cameras/` folder for a capture root or the `cameras/` folder itself."""
    path = Path(path)
    return path if path.name == "cameras" or not (path / "cameras").is_dir() else path / "cameras"


def read_mvhumanpp(path: str | Path, image_sizes: ImageSizes | None = None) -> dict[str, Camera]:
    """Read every `cameras/<cam>/camera.npz` under the capture at `path`."""
    folder = cameras_folder(path)
    files = sorted(folder.glob("*/camera.npz"))
    if not files:
        raise CalibrationError("no cameras/<cam>/camera.npz files", path=folder,
                               fix="point at the MVHumanNet++ capture folder holding cameras/")
    cameras = {f.parent.name: _camera(f, image_sizes) for f in files}
    validate_cameras(cameras, folder)
    return cameras


def _camera(file: Path, image_sizes: ImageSizes | None) -> Camera:
    name = file.parent.name
    arrays = read_npz(file, fix=f"copy cameras/{name}/camera.npz again from the MVHumanNet++ download "
                      "(or re-export it)", error=CalibrationError)
    for key in ("intrinsic", "extrinsic"):
        if key not in arrays:
            raise CalibrationError(f"missing key '{key}' (has {sorted(arrays)})", path=file,
                                   camera=name, fix="camera.npz needs 'intrinsic' and 'extrinsic'")
    ext = arrays["extrinsic"]
    rows = ext.shape[0] if ext.ndim == 2 else 0
    ext = array_of_shape(ext, (rows if rows in (3, 4) else 3, 4), key="extrinsic", path=file,
                         camera=name)
    if image_sizes is not None and name in image_sizes:
        w, h = image_sizes[name]
    else:
        w, h = _size_from_images(file.parent.parent.parent, name, file)
    return Camera(
        name=name,
        K=array_of_shape(arrays["intrinsic"], (3, 3), key="intrinsic", path=file, camera=name),
        dist=arrays.get("dist", np.zeros(0)).astype(np.float64).reshape(-1),
        R=ext[:3, :3], t=ext[:3, 3], width=w, height=h,
    )


def _size_from_images(capture: Path, name: str, file: Path) -> tuple[int, int]:
    for folder in [capture / name, *sorted(capture.glob(f"*/{name}"))]:
        if folder.is_dir() and folder.parent.name != "cameras":
            images = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if images:
                return image_size(images[0], calib_path=file, camera=name)
    return size_from(None, name, calib_path=file, what=f"no images of '{name}' under {capture}")


def write_mvhumanpp(cameras: dict[str, Camera], path: str | Path) -> None:
    """Write `<path>/cameras/<cam>/camera.npz` for each camera (float64, atomic per file)."""
    folder = Path(path) / "cameras"
    validate_cameras(cameras, folder)
    for name, cam in cameras.items():
        arrays = {"intrinsic": cam.K, "extrinsic": np.concatenate([cam.R, cam.t[:, None]], axis=1)}
        if cam.has_distortion:
            arrays["dist"] = cam.dist
        write_npz(folder / name / "camera.npz", **arrays)
