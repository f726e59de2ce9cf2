"""COLMAP sparse models (text or binary), read and written with pycolmap.

Camera models PINHOLE, SIMPLE_PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV and FULL_OPENCV
map to our K + OpenCV distortion (COLMAP's OPENCV/FULL_OPENCV are the same polynomial
as OpenCV's). COLMAP puts the centre of the top-left pixel at (0.5, 0.5), we put it
at (0, 0): our cx, cy = COLMAP's - 0.5. `cam_from_world` is world→camera as ours;
COLMAP's scale is whatever the reconstruction chose (meters only if it was scaled).

A camera is named after its images: the folder of the image name (`cam01/000000.jpg`
→ `cam01`), else the file stem (`cam01.jpg` → `cam01`). All images of one camera must
share one pose and one intrinsics (a fixed multi-view rig).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path, PurePosixPath
from typing import TYPE_CHECKING

import numpy as np

from dynahuman_tools.calib._files import atomic_paths
from dynahuman_tools.calib.validate import check_representable, validate_cameras
from dynahuman_tools.camera import Camera
from dynahuman_tools.errors import CalibrationError
from dynahuman_tools.io import TEMP_PREFIX

if TYPE_CHECKING:
    import pycolmap  # imported lazily inside functions: it costs ~0.7 s per process

_MODEL_FILES = ("cameras", "images", "points3D", "rigs", "frames")
_SUPPORTED = ("SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV", "FULL_OPENCV")


def read_colmap(model_dir: str | Path) -> dict[str, Camera]:
    """Read a COLMAP sparse model folder (`cameras`, `images` `.txt` or `.bin`)."""
    import pycolmap

    model_dir = Path(model_dir)
    try:
        rec = pycolmap.Reconstruction(str(model_dir))
    except (ValueError, RuntimeError) as e:
        raise CalibrationError(f"not a readable COLMAP model ({e})", path=model_dir,
                               fix="point at the folder holding cameras.bin|txt and images.bin|txt "
                               "(usually sparse/0)") from None
    cameras: dict[str, Camera] = {}
    sources: dict[str, str] = {}
    for image_id in sorted(rec.images):
        image = rec.images[image_id]
        if not image.has_pose:
            continue
        cam = _camera(camera_name(image.name), rec.cameras[image.camera_id], image, model_dir)
        if cam.name in cameras and not cameras[cam.name].allclose(cam, atol=1e-6):
            raise CalibrationError(
                f"images '{sources[cam.name]}' and '{image.name}' belong to one camera but have "
                "different poses or intrinsics", path=model_dir, camera=cam.name,
                fix="name images <camera>/<frame>.jpg with one folder per fixed camera",
            )
        cameras.setdefault(cam.name, cam)
        sources.setdefault(cam.name, image.name)
    validate_cameras(cameras, model_dir)
    return cameras


def camera_name(image_name: str) -> str:
    """`cam01/000000.jpg` → `cam01`; `cam01.jpg` → `cam01`."""
    p = PurePosixPath(image_name.replace("\\", "/"))
    return p.parent.name if p.parent.name else p.stem


def _camera(name: str, cam: pycolmap.Camera, image: pycolmap.Image, path: Path) -> Camera:
    model = cam.model.name
    p = np.asarray(cam.params, dtype=np.float64)
    if model == "SIMPLE_PINHOLE":
        (fx, cx, cy), dist = p, []
        fy = fx
    elif model == "PINHOLE":
        (fx, fy, cx, cy), dist = p, []
    elif model == "SIMPLE_RADIAL":
        fx, cx, cy, k = p
        fy, dist = fx, [k, 0, 0, 0]
    elif model == "RADIAL":
        fx, cx, cy, k1, k2 = p
        fy, dist = fx, [k1, k2, 0, 0]
    elif model in ("OPENCV", "FULL_OPENCV"):
        fx, fy, cx, cy = p[:4]
        dist = p[4:]
    else:
        raise CalibrationError(
            f"camera model {model} is not a pinhole + OpenCV distortion model",
            path=path, camera=name,
            fix=f"use one of {', '.join(_SUPPORTED)} or undistort with `colmap image_undistorter`",
        )
    K = np.array([[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1]])
    pose = image.cam_from_world().matrix()
    return Camera(name, K, np.asarray(dist), pose[:, :3], pose[:, 3], cam.width, cam.height)


def write_colmap(
    cameras: dict[str, Camera],
    model_dir: str | Path,
    binary: bool = False,
    image_name: str = "{camera}/000000.jpg",
) -> None:
    """Write `cameras` as a COLMAP sparse model (one image per camera, no points).

    Model PINHOLE without distortion, OPENCV when only k1 k2 p1 p2 are set, FULL_OPENCV
    otherwise. Images are named `image_name.format(camera=name)`. The files of the other
    encoding (`.bin` when writing text and vice versa) are removed so readers cannot pick
    up a stale model. All files are renamed into place together.
    """
    import pycolmap

    model_dir = Path(model_dir)
    validate_cameras(cameras, model_dir)
    check_representable(cameras, model_dir, fmt="COLMAP", dist_terms=8)
    rec = pycolmap.Reconstruction()
    for i, (name, cam) in enumerate(cameras.items(), start=1):
        rec.add_camera_with_trivial_rig(_colmap_camera(i, cam))
        image = pycolmap.Image(name=image_name.format(camera=name), camera_id=i, image_id=i)
        rt = np.concatenate([cam.R, cam.t[:, None]], axis=1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(rt))
    model_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=TEMP_PREFIX, dir=model_dir) as tmp:
        (rec.write_binary if binary else rec.write_text)(tmp)
        written = sorted(Path(tmp).iterdir())
        with atomic_paths([model_dir / f.name for f in written]) as temps:
            for src, dst in zip(written, temps):
                os.replace(src, dst)
    stale = ".txt" if binary else ".bin"
    for stem in _MODEL_FILES:
        (model_dir / f"{stem}{stale}").unlink(missing_ok=True)


def _colmap_camera(camera_id: int, cam: Camera) -> pycolmap.Camera:
    import pycolmap

    d = np.concatenate([cam.dist, np.zeros(8 - cam.dist.size)])
    cx, cy = cam.cx + 0.5, cam.cy + 0.5
    if not cam.has_distortion:
        model, params = "PINHOLE", [cam.fx, cam.fy, cx, cy]
    elif not np.any(d[4:]):
        model, params = "OPENCV", [cam.fx, cam.fy, cx, cy, *d[:4]]
    else:
        model, params = "FULL_OPENCV", [cam.fx, cam.fy, cx, cy, *d]
    out = pycolmap.Camera.create_from_model_name(camera_id, model, cam.fx, cam.width, cam.height)
    out.params = params
    return out
