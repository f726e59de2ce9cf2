"""One entry point for every calibration format: by name, or recognised from the path."""

from __future__ import annotations

from pathlib import Path

from dynahuman_tools.calib._files import ImageSizes
from dynahuman_tools.calib.actorshq import read_actorshq
from dynahuman_tools.calib.cameras_json import read_cameras_json
from dynahuman_tools.calib.colmap import read_colmap
from dynahuman_tools.calib.easymocap import read_easymocap
from dynahuman_tools.calib.mvhumanpp import cameras_folder, read_mvhumanpp
from dynahuman_tools.calib.zju import read_zju
from dynahuman_tools.camera import Camera
from dynahuman_tools.errors import CalibrationError

FORMATS = {
    "json": "our cameras.json (a .json file, or a dataset folder holding cameras.json)",
    "easymocap": "intri.yml + extri.yml (either file, or their folder)",
    "colmap": "a COLMAP sparse model folder with cameras.bin|txt and images.bin|txt "
    "(or a folder holding sparse/0)",
    "zju": "ZJU-MoCap annots.npy (the file, or its folder)",
    "actorshq": "ActorsHQ calibration.csv (the file, or its folder)",
    "mvhumanpp": "MVHumanNet++ capture folder with cameras/<cam>/camera.npz",
}


def read_calibration(
    path: str | Path, format: str | None = None, image_sizes: ImageSizes | None = None
) -> dict[str, Camera]:
    """Read the calibration at `path` in `format` (one of `FORMATS`), or detect the format.

    `image_sizes` ({camera: (width, height)}) supplies sizes for formats that do not
    store them; without it they are read from the capture's images where possible.
    """
    path = Path(path)
    if format is None:
        format, path = detect_format(path)
    else:
        format = format.lower()
        if format not in FORMATS:
            raise CalibrationError(
                f"unknown calibration format '{format}'", path=path,
                fix=f"use one of: {', '.join(FORMATS)}",
            )
        path = _format_path(format, path)
    if format == "json":
        return read_cameras_json(path)
    if format == "easymocap":
        return read_easymocap(path / "intri.yml", path / "extri.yml", image_sizes)
    if format == "colmap":
        return read_colmap(path)
    if format == "zju":
        return read_zju(path, image_sizes)[0]
    if format == "actorshq":
        return read_actorshq(path)
    return read_mvhumanpp(path, image_sizes)


def detect_format(path: str | Path) -> tuple[str, Path]:
    """(format name, path the reader takes) for a calibration file or folder."""
    path = Path(path)
    if not path.exists():
        raise CalibrationError("no such file or folder", path=path, fix="check the path")
    for name in FORMATS:
        found = _locate(name, path)
        if found is not None:
            return name, found
    raise CalibrationError(
        "cannot tell the calibration format", path=path,
        fix="pass --calib-format; known formats: "
        + "; ".join(f"{k}: {v}" for k, v in FORMATS.items()),
    )


def _format_path(format: str, path: Path) -> Path:
    found = _locate(format, path)
    if found is None:
        raise CalibrationError(f"does not look like format '{format}'", path=path,
                               fix=f"expected {FORMATS[format]}")
    return found


def _locate(format: str, path: Path) -> Path | None:
    """The path `format`'s reader takes, if `path` is (or holds) a calibration of that format."""
    folder = path if path.is_dir() else path.parent
    if format == "json":
        if path.is_file() and path.suffix == ".json":
            return path
        return folder / "cameras.json" if path.is_dir() and (folder / "cameras.json").is_file() else None
    if format == "easymocap":
        ok = (folder / "intri.yml").is_file() and (folder / "extri.yml").is_file()
        return folder if ok and (path.is_dir() or path.name in ("intri.yml", "extri.yml")) else None
    if format == "colmap":
        if not path.is_dir():
            return None
        for candidate in (path, path / "sparse" / "0", path / "sparse"):
            if _is_colmap_model(candidate):
                return candidate
        return None
    if format == "zju":
        if path.is_file():
            return path if path.suffix == ".npy" else None
        return path / "annots.npy" if (path / "annots.npy").is_file() else None
    if format == "actorshq":
        if path.is_file():
            return path if path.suffix == ".csv" else None
        return path / "calibration.csv" if (path / "calibration.csv").is_file() else None
    if path.is_dir() and any(cameras_folder(path).glob("*/camera.npz")):
        return path
    return None


def _is_colmap_model(folder: Path) -> bool:
    return any(
        (folder / f"cameras{ext}").is_file() and (folder / f"images{ext}").is_file()
        for ext in (".bin", ".txt")
    )
