"""EasyMocap `intri.yml` + `extri.yml` (OpenCV FileStorage YAML).

Keys: `names` (sequence of camera names); intri: `K_<n>` 3x3, `dist_<n>` (or `D_<n>`)
1x5 OpenCV distortion, optional `H_<n>`, `W_<n>` image size; extri: `R_<n>` 3x1
Rodrigues vector and `Rot_<n>` 3x3 (world→camera), `T_<n>` 3x1 in meters. Pixel
centres at integers, as in OpenCV, so values map one to one to our convention.

OpenCV 5 writes a `%YAML 1.2` header, files in the wild start with `%YAML:1.0`; both
are read (a header this OpenCV refuses is rewritten in memory before parsing).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from dynahuman_tools.calib._files import ImageSizes, atomic_paths, size_from
from dynahuman_tools.calib.validate import array_of_shape, validate_cameras
from dynahuman_tools.camera import Camera
from dynahuman_tools.errors import CalibrationError


def read_easymocap(
    intri: str | Path, extri: str | Path, image_sizes: ImageSizes | None = None
) -> dict[str, Camera]:
    """Read EasyMocap intrinsics/extrinsics; sizes come from `H_/W_` or `image_sizes`."""
    intri, extri = Path(intri), Path(extri)
    fi, fe = _open(intri), _open(extri)
    try:
        names = _names(fi, intri) or _names(fe, extri)
        if not names:
            raise CalibrationError("no 'names' list of cameras", path=intri,
                                   fix="add `names: [\"cam0\", ...]` to intri.yml")
        cameras = {n: _camera(n, fi, fe, intri, extri, image_sizes) for n in names}
    finally:
        fi.release()
        fe.release()
    validate_cameras(cameras, intri, extrinsics_path=extri)
    return cameras


def _open(path: Path) -> cv2.FileStorage:
    if not path.is_file():
        raise CalibrationError("file not found", path=path, fix="check the path")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        if fs.isOpened():
            return fs
    except (cv2.error, SystemError):
        pass
    return _open_rewritten_header(path)


def _open_rewritten_header(path: Path) -> cv2.FileStorage:
    """Parse `path` from memory with its `%YAML` directive dropped (OpenCV accepts none)."""
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    if lines and lines[0].startswith("%YAML"):
        lines = lines[1:]
    try:
        fs = cv2.FileStorage("\n".join(lines) + "\n", cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    except (cv2.error, SystemError) as e:
        cause = e.__cause__ or e
        raise CalibrationError(f"not a readable OpenCV YAML file ({str(cause).strip()})",
                               path=path, fix="check the file for truncation or editing errors") from None
    if not fs.isOpened():
        raise CalibrationError("not a readable OpenCV YAML file", path=path,
                               fix="check the file for truncation or editing errors")
    return fs


def _names(fs: cv2.FileStorage, path: Path) -> list[str]:
    node = fs.getNode("names")
    if node.empty():
        return []
    if not node.isSeq():
        raise CalibrationError("'names' is not a list", path=path, fix="store `names` as a sequence")
    return [_scalar_text(node.at(i)) for i in range(node.size())]


def _scalar_text(node: cv2.FileNode) -> str:
    if node.isString():
        return node.string()
    value = node.real()
    return str(int(value)) if float(value).is_integer() else str(value)


def _matrix(fs: cv2.FileStorage, key: str) -> np.ndarray | None:
    node = fs.getNode(key)
    if node.empty():
        return None
    m = node.mat()
    return None if m is None else np.asarray(m, dtype=np.float64)


def _number(fs: cv2.FileStorage, key: str) -> float | None:
    node = fs.getNode(key)
    return None if node.empty() else float(node.real())


def _camera(name, fi, fe, intri: Path, extri: Path, image_sizes) -> Camera:
    K = _matrix(fi, f"K_{name}")
    if K is None:
        raise CalibrationError(f"missing 'K_{name}'", path=intri, camera=name,
                               fix=f"every camera in `names` needs K_{name}")
    dist = _matrix(fi, f"dist_{name}")
    if dist is None:
        dist = _matrix(fi, f"D_{name}")
    rot = _matrix(fe, f"Rot_{name}")
    if rot is None:
        rvec = _matrix(fe, f"R_{name}")
        if rvec is None:
            raise CalibrationError(f"missing 'Rot_{name}' and 'R_{name}'", path=extri, camera=name,
                                   fix=f"store the rotation as R_{name} (3x1 Rodrigues) or Rot_{name}")
        rot = cv2.Rodrigues(array_of_shape(rvec, (3, 1), key=f"R_{name}", path=extri, camera=name))[0]
    T = _matrix(fe, f"T_{name}")
    if T is None:
        raise CalibrationError(f"missing 'T_{name}'", path=extri, camera=name,
                               fix=f"store the translation as T_{name} (3x1, meters)")
    h, w = _number(fi, f"H_{name}"), _number(fi, f"W_{name}")
    if h is None or w is None:
        w, h = size_from(image_sizes, name, calib_path=intri,
                         what=f"intri.yml has no H_{name}/W_{name}")
    return Camera(
        name=name,
        K=array_of_shape(K, (3, 3), key=f"K_{name}", path=intri, camera=name),
        dist=np.zeros(0) if dist is None else dist.reshape(-1),
        R=array_of_shape(rot, (3, 3), key=f"Rot_{name}", path=extri, camera=name),
        t=array_of_shape(T, (3,), key=f"T_{name}", path=extri, camera=name),
        width=int(w),
        height=int(h),
    )


def write_easymocap(cameras: dict[str, Camera], intri: str | Path, extri: str | Path) -> None:
    """Write `cameras` as EasyMocap `intri.yml` / `extri.yml`, both atomically, with H/W."""
    intri, extri = Path(intri), Path(extri)
    validate_cameras(cameras, intri)
    with atomic_paths([intri, extri]) as (tmp_intri, tmp_extri):
        fi = cv2.FileStorage(str(tmp_intri), cv2.FILE_STORAGE_WRITE)
        fe = cv2.FileStorage(str(tmp_extri), cv2.FILE_STORAGE_WRITE)
        for fs in (fi, fe):
            _write_names(fs, list(cameras))
        for name, cam in cameras.items():
            fi.write(f"K_{name}", cam.K)
            fi.write(f"dist_{name}", _opencv_dist(cam.dist)[None])
            fi.write(f"H_{name}", cam.height)
            fi.write(f"W_{name}", cam.width)
            fe.write(f"R_{name}", cv2.Rodrigues(cam.R)[0])
            fe.write(f"Rot_{name}", cam.R)
            fe.write(f"T_{name}", cam.t[:, None])
        fi.release()
        fe.release()


def _write_names(fs: cv2.FileStorage, names: list[str]) -> None:
    fs.startWriteStruct("names", cv2.FileNode_SEQ)
    for n in names:
        fs.write("", n)
    fs.endWriteStruct()


def _opencv_dist(dist: np.ndarray) -> np.ndarray:
    """EasyMocap stores at least the 5 OpenCV terms; 8-term models keep all 8."""
    return np.concatenate([dist, np.zeros(max(0, 5 - dist.size))])
