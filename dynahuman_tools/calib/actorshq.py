"""ActorsHQ `calibration.csv`.

Header `name, w, h, rx, ry, rz, tx, ty, tz, fx, fy, px, py` (the layout of HumanRF's
`read_calibration_csv` / `write_calibration_csv`): r is the camera→world rotation as
axis-angle, t the camera centre in world coordinates (meters); camera axes are
right-down-forward like OpenCV. Intrinsics are normalised: fx, px by the image width,
fy, py by the height, so the same file serves the 1x/2x/4x downscaled image folders
(HumanRF keeps the normalised values and only divides w, h when downscaling).

Principal point: we use `cx = px * w - 0.5`. A normalised coordinate is resolution
independent only if pixel *corners* sit at integers (the continuous image spans
[0, w]); a downscale by s maps corner-convention coordinates to x / s, which is
exactly what keeping px fixed does. Our convention puts pixel *centres* at integers,
half a pixel from the corner convention, hence the -0.5 (and `(cx + 0.5) / w` on
writing). The file stores no distortion.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import cv2
import numpy as np

from dynahuman_tools.calib.validate import check_representable, validate_cameras
from dynahuman_tools.camera import Camera
from dynahuman_tools.errors import CalibrationError
from dynahuman_tools.io import write_text

FIELDS = ("name", "w", "h", "rx", "ry", "rz", "tx", "ty", "tz", "fx", "fy", "px", "py")


def read_actorshq(path: str | Path) -> dict[str, Camera]:
    """Read an ActorsHQ `calibration.csv` into world→camera pixel-centre cameras."""
    path = Path(path)
    if not path.is_file():
        raise CalibrationError("file not found", path=path, fix="check the path to calibration.csv")
    rows = list(csv.DictReader(io.StringIO(path.read_text(encoding="utf-8")), skipinitialspace=True))
    if not rows:
        raise CalibrationError("no camera rows", path=path, fix=f"header: {', '.join(FIELDS)}")
    missing = [f for f in FIELDS if f not in rows[0]]
    if missing:
        raise CalibrationError(f"missing column(s) {', '.join(missing)}", path=path,
                               fix=f"the header must be: {', '.join(FIELDS)}")
    cameras = {}
    for line, row in enumerate(rows, start=2):
        cam = _camera(row, path, line)
        cameras[cam.name] = cam
    validate_cameras(cameras, path)
    return cameras


def _camera(row: dict, path: Path, line: int) -> Camera:
    name = row["name"].strip()
    try:
        w, h = int(row["w"]), int(row["h"])
        v = {k: float(row[k]) for k in FIELDS[3:]}
    except (TypeError, ValueError) as e:
        raise CalibrationError(f"line {line}: not a number ({e})", path=path, camera=name,
                               fix="w, h are integers; the other columns are decimal numbers") from None
    R_c2w = cv2.Rodrigues(np.array([v["rx"], v["ry"], v["rz"]]))[0]
    R = R_c2w.T
    centre = np.array([v["tx"], v["ty"], v["tz"]])
    K = np.array([[v["fx"] * w, 0, v["px"] * w - 0.5], [0, v["fy"] * h, v["py"] * h - 0.5], [0, 0, 1]])
    return Camera(name, K, np.zeros(0), R, -R @ centre, w, h)


def write_actorshq(cameras: dict[str, Camera], path: str | Path) -> None:
    """Write `cameras` as an ActorsHQ `calibration.csv` (no distortion, no skew)."""
    path = Path(path)
    validate_cameras(cameras, path)
    check_representable(cameras, path, fmt="ActorsHQ calibration.csv", dist_terms=0)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(FIELDS)
    for name, cam in cameras.items():
        r = cv2.Rodrigues(cam.R.T)[0].reshape(3)
        w, h = cam.width, cam.height
        values = [*r, *cam.center, cam.fx / w, cam.fy / h, (cam.cx + 0.5) / w, (cam.cy + 0.5) / h]
        writer.writerow([name, w, h, *(repr(float(x)) for x in values)])
    write_text(path, out.getvalue())
