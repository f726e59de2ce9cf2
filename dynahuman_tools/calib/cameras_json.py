"""Our `cameras.json`: `{name: {K 3x3, dist [0|4|5|8], R 3x3, t [3], width, height}}`.

Meters, world→camera `x_cam = R x_world + t`, OpenCV distortion, pixel centres at integers.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dynahuman_tools.calib.validate import array_of_shape, validate_cameras
from dynahuman_tools.camera import Camera
from dynahuman_tools.errors import CalibrationError
from dynahuman_tools.io import write_json

_KEYS = ("K", "R", "t", "width", "height")


def read_cameras_json(path: str | Path) -> dict[str, Camera]:
    """Read and validate a `cameras.json`; raise CalibrationError naming the bad key."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CalibrationError("file not found", path=path, fix="check the path") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CalibrationError(f"not valid JSON ({e})", path=path,
                               fix="re-write the file with `write_cameras_json`") from None
    if not isinstance(data, dict):
        raise CalibrationError(
            f"top level is a {type(data).__name__}, expected an object {{camera name: camera}}",
            path=path, fix="store one entry per camera, keyed by its name",
        )
    cameras = {name: _camera_from_entry(name, entry, path) for name, entry in data.items()}
    validate_cameras(cameras, path)
    return cameras


def _camera_from_entry(name: str, entry, path: Path) -> Camera:
    if not isinstance(entry, dict):
        raise CalibrationError(f"entry is a {type(entry).__name__}, expected an object",
                               path=path, camera=name, fix=f"store {{{', '.join(_KEYS)}, dist}}")
    missing = [k for k in _KEYS if k not in entry]
    if missing:
        raise CalibrationError(f"missing key(s) {', '.join(repr(k) for k in missing)}",
                               path=path, camera=name, fix=f"every camera needs {', '.join(_KEYS)}")
    dist = entry.get("dist", [])
    dist = array_of_shape(dist, (np.size(dist),), key="dist", path=path, camera=name)
    if dist.size > 8:
        raise CalibrationError(f"'dist' has {dist.size} coefficients (at most 8)", path=path,
                               camera=name, fix="store k1 k2 p1 p2 [k3 [k4 k5 k6]]")
    sizes = {}
    for key in ("width", "height"):
        value = entry[key]
        if not isinstance(value, int) or isinstance(value, bool):
            raise CalibrationError(f"'{key}' = {value!r} is not an integer", path=path,
                                   camera=name, fix=f"store '{key}' in pixels as an integer")
        sizes[key] = value
    return Camera(
        name=name,
        K=array_of_shape(entry["K"], (3, 3), key="K", path=path, camera=name),
        dist=dist,
        R=array_of_shape(entry["R"], (3, 3), key="R", path=path, camera=name),
        t=array_of_shape(entry["t"], (3,), key="t", path=path, camera=name),
        **sizes,
    )


def write_cameras_json(cameras: dict[str, Camera], path: str | Path) -> None:
    """Validate `cameras` and write them atomically as `cameras.json` at `path`."""
    validate_cameras(cameras, path)
    write_json(path, {name: cam.to_dict() for name, cam in cameras.items()})
