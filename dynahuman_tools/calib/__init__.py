"""Calibration readers and writers, each normalised to our convention.

Meters, world→camera `x_cam = R x_world + t`, OpenCV distortion, pixel (0, 0) at the
centre of the top-left pixel. Every reader validates what it returns
(`validate_cameras`); every writer is atomic.
"""

from dynahuman_tools.calib.actorshq import read_actorshq, write_actorshq
from dynahuman_tools.calib.cameras_json import read_cameras_json, write_cameras_json
from dynahuman_tools.calib.colmap import read_colmap, write_colmap
from dynahuman_tools.calib.detect import FORMATS, detect_format, read_calibration
from dynahuman_tools.calib.easymocap import read_easymocap, write_easymocap
from dynahuman_tools.calib.mvhumanpp import read_mvhumanpp, write_mvhumanpp
from dynahuman_tools.calib.validate import validate_cameras
from dynahuman_tools.calib.zju import read_zju, write_zju

__all__ = [
    "FORMATS",
    "detect_format",
    "read_actorshq",
    "read_calibration",
    "read_cameras_json",
    "read_colmap",
    "read_easymocap",
    "read_mvhumanpp",
    "read_zju",
    "validate_cameras",
    "write_actorshq",
    "write_cameras_json",
    "write_colmap",
    "write_easymocap",
    "write_mvhumanpp",
    "write_zju",
]
