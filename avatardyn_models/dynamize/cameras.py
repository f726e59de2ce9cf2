"""Render cameras of `dyna dynamize`: a calibration the user gives, or an orbit around the motion.

    cams = load_render_cameras("data/s02", names=["cam00", "cam05"])   # {name: Camera}
    path = orbit_path(vertices_per_frame, frames=60, size=512)          # [Camera] per frame

Given cameras are read with `dynahuman_tools.calib.read_calibration` (any supported
format, or a dataset's cameras.json) and rendered undistorted. The orbit camera circles the
subject once over the sequence at chest height, looking slightly down, framing the whole
motion's bounding box (+z up, as in our world).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from dynahuman_tools.camera import Camera, look_at
from dynahuman_tools.errors import DynaError

ORBIT = "orbit"


def load_render_cameras(path: str | Path, names: list[str] | None = None, *,
                        scale: float = 1.0) -> dict[str, Camera]:
    """{name: undistorted Camera} from a calibration file/folder or a dataset, optionally
    only `names`, resized by `scale`."""
    from dynahuman_tools.calib import read_calibration

    path = Path(path)
    source = path / "cameras.json" if (path / "cameras.json").is_file() else path
    cameras = read_calibration(source)
    if names:
        unknown = sorted(set(names) - set(cameras))
        if unknown:
            raise DynaError(f"camera(s) {unknown} are not in the calibration", path=source,
                            fix=f"choose from {', '.join(sorted(cameras))}")
        cameras = {n: cameras[n] for n in names}
    out = {}
    for name, cam in cameras.items():
        cam = cam.undistorted()
        if scale != 1.0:
            cam = cam.resized(max(2, round(cam.width * scale)), max(2, round(cam.height * scale)))
        out[name] = cam
    return out


def orbit_path(points: np.ndarray, frames: int, *, size: int = 512, turns: float = 1.0,
               fov_deg: float = 35.0, start_azimuth: float = -math.pi / 2) -> list[Camera]:
    """One camera per frame circling `points` [N,3] (e.g. every posed vertex of the motion)
    `turns` times; square `size` images, focal from `fov_deg`, distance so the bounding
    sphere fits. The first view faces the subject's start orientation (−y)."""
    lo, hi = points.min(0), points.max(0)
    center = (lo + hi) / 2
    radius = float(np.linalg.norm(hi - lo)) / 2
    focal = size / 2 / math.tan(math.radians(fov_deg) / 2)
    distance = radius / math.sin(math.radians(fov_deg) / 2) * 1.05
    cams = []
    for k in range(frames):
        angle = start_azimuth + 2 * math.pi * turns * k / max(frames, 1)
        direction = np.array([math.cos(angle), math.sin(angle), 0.25])
        eye = center + distance * direction / np.linalg.norm(direction)
        cams.append(look_at(f"{ORBIT}_{k:06d}", eye, center, np.array([0.0, 0.0, 1.0]),
                            focal=focal, width=size, height=size))
    return cams
