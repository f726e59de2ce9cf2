"""Plausibility checks every calibration reader runs before returning cameras.

A calibration that is wrong in a way the numbers can reveal (NaN, a matrix that is
not a rotation, a negative focal length, millimetres given as meters) must fail at
ingest with the file and camera named, not three stages later as a blurry texture.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dynahuman_tools.camera import Camera
from dynahuman_tools.errors import CalibrationError

ROTATION_TOL = 1e-6
MAX_CAMERA_SPREAD_M = 50.0


def array_of_shape(value, shape: tuple[int, ...], *, key: str, path, camera: str | None):
    """`value` as a float64 array reshaped to `shape`, or a CalibrationError naming `key`."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise CalibrationError(
            f"'{key}' is not numeric ({e})", path=path, camera=camera,
            fix=f"store '{key}' as a {'x'.join(map(str, shape))} array of numbers",
        ) from None
    if a.size != int(np.prod(shape)):
        raise CalibrationError(
            f"'{key}' has shape {a.shape}, expected {'x'.join(map(str, shape))}",
            path=path, camera=camera,
            fix=f"store '{key}' as a {'x'.join(map(str, shape))} array",
        )
    return a.reshape(shape)


def validate_cameras(
    cameras: dict[str, Camera], path: str | Path, max_spread_m: float = MAX_CAMERA_SPREAD_M,
    *, extrinsics_path: str | Path | None = None,
) -> None:
    """Raise CalibrationError for the first implausible camera in `cameras` read from `path`
    (R and t from `extrinsics_path` when the format keeps them in a second file).

    Checks, per camera: dict key equals `camera.name`; all values finite; R orthonormal
    (`R Rᵀ ≈ I`) with det +1 (tolerance 1e-6); fx, fy > 0; width, height > 0; principal
    point inside the image `[-0.5, width - 0.5] × [-0.5, height - 0.5]`. Over all cameras:
    the median distance of camera centres from their centroid is at most `max_spread_m`
    (a larger spread means millimetres were given to a format that stores meters).
    """
    if not cameras:
        raise CalibrationError(
            "no cameras found", path=path, fix="check that this is the calibration file of the capture"
        )
    extrinsics_path = path if extrinsics_path is None else extrinsics_path
    for key, cam in cameras.items():
        _validate_camera(key, cam, path, extrinsics_path)
    _validate_scale(cameras, extrinsics_path, max_spread_m)


def _validate_camera(key: str, cam: Camera, path, extrinsics_path) -> None:
    name = cam.name
    if key != name:
        raise CalibrationError(
            f"stored under key '{key}' but named '{name}'", path=path, camera=name,
            fix="use the camera name as its key",
        )
    for field in ("K", "dist", "R", "t"):
        value = getattr(cam, field)
        if not np.all(np.isfinite(value)):
            raise CalibrationError(
                f"{field} has non-finite values: {np.array2string(value.reshape(-1), precision=4)}",
                path=extrinsics_path if field in ("R", "t") else path, camera=name,
                fix=f"re-export the calibration; {field} must be finite",
            )
    R = cam.R
    ortho_err = float(np.abs(R @ R.T - np.eye(3)).max())
    if ortho_err > ROTATION_TOL:
        raise CalibrationError(
            f"R is not orthonormal (max |R Rᵀ - I| = {ortho_err:.3g}): "
            f"{np.array2string(R.reshape(-1), precision=6)}",
            path=extrinsics_path, camera=name,
            fix="store a rotation matrix (or axis-angle), not a scaled or sheared matrix",
        )
    det = float(np.linalg.det(R))
    if abs(det - 1.0) > ROTATION_TOL:
        raise CalibrationError(
            f"R has determinant {det:.6g} (a reflection, not a rotation)", path=extrinsics_path,
            camera=name,
            fix="the file may use a left-handed or flipped-axis convention; convert to OpenCV "
            "(x right, y down, z forward)",
        )
    if cam.width <= 0 or cam.height <= 0:
        raise CalibrationError(
            f"image size {cam.width}x{cam.height} is not positive", path=path, camera=name,
            fix="give the image width and height in pixels",
        )
    if cam.fx <= 0 or cam.fy <= 0:
        raise CalibrationError(
            f"focal length fx={cam.fx:.6g}, fy={cam.fy:.6g} must be > 0", path=path, camera=name,
            fix="store positive focal lengths in pixels",
        )
    if not (-0.5 <= cam.cx <= cam.width - 0.5 and -0.5 <= cam.cy <= cam.height - 0.5):
        raise CalibrationError(
            f"principal point ({cam.cx:.6g}, {cam.cy:.6g}) lies outside the "
            f"{cam.width}x{cam.height} image",
            path=path, camera=name,
            fix="check the image size and whether cx, cy are normalised or in another resolution",
        )


def _validate_scale(cameras: dict[str, Camera], path, max_spread_m: float) -> None:
    centres = np.stack([c.center for c in cameras.values()])
    if len(centres) >= 2:
        spread = float(np.median(np.linalg.norm(centres - centres.mean(axis=0), axis=1)))
    else:
        spread = float(np.linalg.norm(centres[0]))
    if spread > max_spread_m:
        raise CalibrationError(
            f"camera centres are ~{spread:.0f} m apart: the file looks like millimetres; "
            "this format stores meters",
            path=path, camera=next(iter(cameras)),
            fix="divide the translations by 1000 (or re-export the calibration in meters)",
        )


def check_representable(
    cameras: dict[str, Camera], path, *, fmt: str, dist_terms: int, skew: bool = False
) -> None:
    """Raise CalibrationError when `fmt` cannot store a camera's distortion or skew exactly."""
    for name, cam in cameras.items():
        d = cam.dist
        if np.any(d[dist_terms:] != 0):
            raise CalibrationError(
                f"has {d.size} distortion terms {np.array2string(d, precision=4)}; {fmt} stores "
                f"{'none' if dist_terms == 0 else f'at most {dist_terms}'}",
                path=path, camera=name,
                fix="write a format that keeps the distortion (cameras.json, EasyMocap, COLMAP) "
                "or undistort the images first",
            )
        if not skew and cam.K[0, 1] != 0:
            raise CalibrationError(
                f"has skew K[0,1] = {cam.K[0, 1]:.6g}; {fmt} cannot store skew", path=path,
                camera=name, fix="write cameras.json or EasyMocap, which keep the full K",
            )
