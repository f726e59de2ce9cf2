"""ZJU-MoCap `annots.npy`: a pickled dict of cameras and per-frame image lists.

Read with `safe_pickle.load_npy`, which rebuilds only dicts, lists, strings and arrays.

Layout: `cams: {K: [C,3,3], D: [C,5,1], R: [C,3,3], T: [C,3,1]}` with R, T world→camera
and T in MILLIMETRES (converted to meters here), OpenCV distortion; `ims: [{ims:
["Camera_B1/000000.jpg", ...]}, ...]`, one entry per frame, the i-th path belonging to
camera i. Cameras are named after the folder of their image paths. The file has no
image size: it comes from `image_sizes` or from the first image of each camera,
relative to the folder of `annots.npy`.
"""

from __future__ import annotations

from pathlib import Path, PurePosixPath

import numpy as np

from dynahuman_tools.calib._files import ImageSizes, atomic_paths, image_size
from dynahuman_tools.calib.validate import array_of_shape, check_representable, validate_cameras
from dynahuman_tools.camera import Camera
from dynahuman_tools.errors import CalibrationError
from dynahuman_tools.safe_pickle import load_npy

MM_PER_M = 1000.0


def read_zju(
    path: str | Path, image_sizes: ImageSizes | None = None
) -> tuple[dict[str, Camera], list[list[str]]]:
    """Read `annots.npy` → (cameras in meters, per-frame lists of image paths)."""
    path = Path(path)
    annots = _load(path)
    frames = _frame_lists(annots, path)
    names = [_camera_name(p) for p in frames[0]]
    cameras = {}
    for i, name in enumerate(names):
        if image_sizes is not None and name in image_sizes:
            size = image_sizes[name]
        else:
            size = image_size(path.parent / frames[0][i], calib_path=path, camera=name)
        cameras[name] = _camera(annots["cams"], i, name, size, path)
    validate_cameras(cameras, path)
    return cameras, frames


def _camera(cams: dict, i: int, name: str, size: tuple[int, int], path: Path) -> Camera:
    def arr(key: str, shape: tuple[int, ...]) -> np.ndarray:
        return array_of_shape(np.asarray(cams[key][i]), shape, key=f"cams/{key}[{i}]",
                              path=path, camera=name)

    dist = np.asarray(cams["D"][i], dtype=np.float64).reshape(-1)
    return Camera(name, arr("K", (3, 3)), dist, arr("R", (3, 3)), arr("T", (3,)) / MM_PER_M,
                  int(size[0]), int(size[1]))


def _load(path: Path) -> dict:
    if not path.is_file():
        raise CalibrationError("file not found", path=path, fix="check the path to annots.npy")
    # annots.npy is a pickled dict by design of ZJU-MoCap: the restricted unpickler
    # rebuilds its dicts, lists and arrays and refuses any global that could run code.
    data = load_npy(path)
    annots = data.item() if data.dtype == object and data.shape == () else data
    if not isinstance(annots, dict) or "cams" not in annots or "ims" not in annots:
        raise CalibrationError("expected a dict with keys 'cams' and 'ims'", path=path,
                               fix="use the annots.npy shipped with the ZJU-MoCap sequence")
    if not isinstance(annots["cams"], dict) or not isinstance(annots["ims"], list | tuple):
        raise CalibrationError(f"'cams' is a {type(annots['cams']).__name__} and 'ims' a "
                               f"{type(annots['ims']).__name__}, expected a dict and a list", path=path,
                               fix="use the annots.npy shipped with the ZJU-MoCap sequence")
    missing = [k for k in ("K", "D", "R", "T") if k not in annots["cams"]]
    if missing:
        raise CalibrationError(f"'cams' lacks {', '.join(missing)}", path=path,
                               fix="cams needs K, D, R and T")
    return annots


def _frame_lists(annots: dict, path: Path) -> list[list[str]]:
    if not all(isinstance(entry, dict) and "ims" in entry for entry in annots["ims"]):
        raise CalibrationError("an entry of 'ims' is not a dict with key 'ims'", path=path,
                               fix="each frame of 'ims' needs {'ims': [one image path per camera]}")
    frames = [[str(p) for p in entry["ims"]] for entry in annots["ims"]]
    if not frames or not frames[0]:
        raise CalibrationError("'ims' lists no images", path=path,
                               fix="the camera names come from the image paths of frame 0")
    counts = {key: _count(annots["cams"][key]) for key in ("K", "D", "R", "T")}
    if len(set(counts.values())) != 1:
        raise CalibrationError(f"'cams' has differing numbers of cameras {counts}", path=path,
                               fix="cams K, D, R and T need one entry per camera")
    n_cams = counts["K"]
    if len(frames[0]) != n_cams:
        raise CalibrationError(f"frame 0 lists {len(frames[0])} images for {n_cams} cameras",
                               path=path, fix="ims[0]['ims'] needs one image per camera")
    return frames


def _count(value) -> int:
    """Entries of a per-camera list or array (0 for anything else)."""
    listed = isinstance(value, list | tuple) or (isinstance(value, np.ndarray) and value.ndim > 0)
    return len(value) if listed else 0


def _camera_name(image_path: str) -> str:
    p = PurePosixPath(image_path.replace("\\", "/"))
    return p.parent.name if p.parent.name else p.stem


def write_zju(
    cameras: dict[str, Camera], path: str | Path, frame_image_lists: list[list[str]]
) -> None:
    """Write `annots.npy` (T in millimetres); camera order follows `frame_image_lists[0]`."""
    path = Path(path)
    validate_cameras(cameras, path)
    check_representable(cameras, path, fmt="ZJU-MoCap annots.npy", dist_terms=5, skew=True)
    order = [_camera_name(p) for p in frame_image_lists[0]]
    unknown = [n for n in order if n not in cameras]
    if unknown or len(order) != len(cameras):
        raise CalibrationError(
            f"frame 0 images name cameras {order}, the calibration has {list(cameras)}",
            path=path, fix="list one image per camera in each frame, in folder <camera>/",
        )
    cams = [cameras[n] for n in order]
    annots = {
        "cams": {
            "K": np.stack([c.K for c in cams]),
            "D": np.stack([np.concatenate([c.dist, np.zeros(5 - c.dist.size)])[:, None] for c in cams]),
            "R": np.stack([c.R for c in cams]),
            "T": np.stack([c.t[:, None] * MM_PER_M for c in cams]),
        },
        "ims": [{"ims": list(frame)} for frame in frame_image_lists],
    }
    with atomic_paths([path]) as (tmp,):
        np.save(tmp, np.array(annots, dtype=object), allow_pickle=True)
