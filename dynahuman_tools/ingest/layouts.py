"""Discovering a capture on disk into one neutral description, whatever its layout.

A layout knows where a source puts its calibration, its per-camera images or videos and
its masks; it returns a `Capture`: cameras (via `dynahuman_tools.calib`), and for every
camera an ordered map frame index → media source, plus optional mask files. Checking the
capture (frames present, sizes, files intact) is `checks.py`'s job, so every layout gets
the same checks and messages.

Supported layouts (`SRC` is the folder given to `dyna ingest`):

- `easymocap`: `intri.yml`, `extri.yml`, `images/<cam>/<frame>.jpg` or
  `videos/<cam>.mp4`; masks in `mask/<cam>/` or `masks/<cam>/`. World Z-up.
- `zju`: ZJU-MoCap `annots.npy` (cameras + per-frame image lists `ims`); frame `i` is
  entry `i` of `ims` (the file names of some sequences carry time stamps, not indices);
  masks at the image's relative path under `mask_cihp/` or `mask/`, as `.png`. World Z-up.
- `colmap`: a sparse model in `sparse/0/` or `sparse/` (cameras named by their image
  folder) + `images/<cam>/<frame>.<ext>`; masks in `masks/<cam>/`. World frame arbitrary.
- `actorshq`: the ActorsHQ resolution folder (`Actor01/Sequence1/4x/`):
  `calibration.csv`, `rgbs/<cam>/<cam>_rgb<frame:06d>.jpg`,
  `masks/<cam>/<cam>_mask<frame:06d>.png`.
- `mvhumanpp`: an MVHumanNet++ outfit folder (`main_data/train/100831/`):
  `cameras/<cam>/camera.npz`, `images/<cam>/<frame>.jpg`, masks in `masks/<cam>/` (or
  MVHumanNet's `fmask/<cam>/`). Files whose name is not a plain number (the selected
  A-pose image `A-2045.jpg`) are not frames of the sequence and are skipped.
- `folders`: one image folder `<cam>/` or one video `<cam>.mp4` per camera directly in
  `SRC`, masks in `SRC/masks/<cam>/`, and a calibration file in any format
  `read_calibration` knows, given with `calib=` (`--calib`; it may lie inside `SRC`,
  e.g. `SRC/cameras.json` or `SRC/sparse/0`).

Frame indices come from the file names: the last integer in the name
(`Cam001_rgb000012.jpg` → 12); frame `i` of a video is its `i`-th frame.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from dynahuman_tools.camera import Camera
from dynahuman_tools.errors import IngestError
from dynahuman_tools.ingest.media import IMAGE_EXTS, image_size
from dynahuman_tools.ingest.video import VIDEO_EXTS, VideoFile

MASK_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


@dataclass(frozen=True)
class Source:
    """Where one frame of one camera comes from: an image file, or frame `index` of a video."""

    path: Path
    index: int | None = None

    @property
    def is_video(self) -> bool:
        return self.index is not None


@dataclass
class Capture:
    """A capture discovered on disk, in no particular source layout.

    Attributes:
        layout: layout name (`easymocap`, `zju`, ...).
        root: the folder the capture was discovered in.
        calibration: the calibration file or folder the cameras came from.
        cameras: name → Camera, as calibrated (source resolution, with distortion).
        media: camera → {frame index → Source}, frames ascending.
        masks: camera → {frame index → mask file}; cameras without masks are absent.
        up_axis: the world up axis of the source ("+z", "-y", ... or "unknown").
        fps: frame rate if the source says (videos), else None.
    """

    layout: str
    root: Path
    calibration: Path
    cameras: dict[str, Camera]
    media: dict[str, dict[int, Source]]
    masks: dict[str, dict[int, Path]] = field(default_factory=dict)
    up_axis: str = "unknown"
    fps: float | None = None

    @property
    def has_video(self) -> bool:
        return any(s.is_video for frames in self.media.values() for s in frames.values())


_LAST_INT = re.compile(r"(\d+)(?!.*\d)")


def frame_index_of(path: Path) -> int | None:
    """The frame index in a file name: its last integer (`cam3_000012.jpg` → 12), or None."""
    m = _LAST_INT.search(path.stem)
    return int(m.group(1)) if m else None


def list_frames(
    folder: Path, exts: tuple[str, ...], *, plain_numbers_only: bool = False
) -> dict[int, Path]:
    """Frame index → file for the files of `folder` with one of `exts`, ascending.

    Raises IngestError for a file whose name has no number, and for two files with the
    same frame number.
    """
    frames: dict[int, Path] = {}
    for p in sorted(folder.iterdir()):
        if not p.is_file() or p.suffix.lower() not in exts or p.name.startswith("."):
            continue
        if plain_numbers_only and not p.stem.isdigit():
            continue
        i = frame_index_of(p)
        if i is None:
            raise IngestError(
                "the file name holds no frame number", path=p,
                fix="name frames by their index (e.g. 000012.jpg) or move the file out of the folder",
            )
        if i in frames:
            raise IngestError(
                f"frame {i} appears twice: '{frames[i].name}' and '{p.name}'", path=folder,
                fix="keep one file per frame index in each camera folder",
            )
        frames[i] = p
    return dict(sorted(frames.items()))


def video_frames(path: Path) -> dict[int, Source]:
    """Frame index → Source for every frame of a video file."""
    with VideoFile(path) as v:
        n = v.frame_count
    return {i: Source(path, i) for i in range(n)}


def camera_media(entries: dict[str, Path], *, plain_numbers_only: bool = False) -> dict[str, dict[int, Source]]:
    """Camera → frames for camera entries that are image folders or video files."""
    media: dict[str, dict[int, Source]] = {}
    for cam, p in sorted(entries.items()):
        if p.is_dir():
            files = list_frames(p, IMAGE_EXTS, plain_numbers_only=plain_numbers_only)
            media[cam] = {i: Source(f) for i, f in files.items()}
        else:
            media[cam] = video_frames(p)
    return media


def camera_entries(folder: Path, *, exclude: tuple[str, ...] = ()) -> dict[str, Path]:
    """Camera name → image folder or video file, for the children of `folder`."""
    if not folder.is_dir():
        raise IngestError(
            "the camera image/video folder is missing", path=folder,
            fix="point SRC at the capture root, or pick the --format that matches its layout",
        )
    entries: dict[str, Path] = {}
    for p in sorted(folder.iterdir()):
        if p.name.startswith(".") or p.name in exclude:
            continue
        if p.is_dir():
            entries[p.name] = p
        elif p.suffix.lower() in VIDEO_EXTS:
            if p.stem in entries:
                raise IngestError(
                    f"camera '{p.stem}' has both an image folder and a video", path=p,
                    fix="keep one of them",
                )
            entries[p.stem] = p
    if not entries:
        raise IngestError(
            "no camera folders or video files found", path=folder,
            fix="put one image folder or one video per camera here",
        )
    return entries


def mask_folders(root: Path, names: tuple[str, ...], cameras: list[str]) -> dict[str, dict[int, Path]]:
    """Camera → frame → mask file from the first of `root/<name>/<cam>/` that exists."""
    for name in names:
        base = root / name
        if base.is_dir():
            return {c: list_frames(base / c, MASK_EXTS) for c in cameras if (base / c).is_dir()}
    return {}


def first_sizes(media: dict[str, dict[int, Source]]) -> dict[str, tuple[int, int]]:
    """Camera → (width, height) of its first frame, for calibrations that do not store sizes."""
    sizes = {}
    for cam, frames in media.items():
        if not frames:
            continue
        src = next(iter(frames.values()))
        if src.is_video:
            with VideoFile(src.path) as v:
                sizes[cam] = (v.width, v.height)
        else:
            sizes[cam] = image_size(src.path)
    return sizes


def _require(path: Path, what: str, layout: str) -> Path:
    if not path.exists():
        raise IngestError(
            f"{what} not found (expected by the '{layout}' layout)", path=path,
            fix="point SRC at the capture root, or pick the --format that matches its layout",
        )
    return path


# ---- layouts -----------------------------------------------------------------------


def discover_easymocap(root: Path, calib: Path | None = None) -> Capture:
    from dynahuman_tools.calib import read_easymocap

    intri = _require(root / "intri.yml", "intrinsics file intri.yml", "easymocap")
    extri = _require(root / "extri.yml", "extrinsics file extri.yml", "easymocap")
    media_dir = root / "images" if (root / "images").is_dir() else root / "videos"
    media = camera_media(camera_entries(media_dir))
    cams = read_easymocap(intri, extri, image_sizes=first_sizes(media))
    masks = mask_folders(root, ("mask", "masks"), list(media))
    return Capture("easymocap", root, intri, cams, media, masks, up_axis="+z", fps=_fps(media))


def discover_zju(root: Path, calib: Path | None = None) -> Capture:
    from dynahuman_tools.calib import read_zju

    annots = _require(root / "annots.npy", "annotation file annots.npy", "zju")
    cams, frame_lists = read_zju(annots)
    media: dict[str, dict[int, Source]] = {c: {} for c in cams}
    for i, paths in enumerate(frame_lists):
        for cam, rel in zip(cams, paths):
            media[cam][i] = Source(root / rel)
    masks: dict[str, dict[int, Path]] = {}
    for name in ("mask_cihp", "mask"):
        if (root / name).is_dir():
            masks = {
                cam: {i: (root / name / s.path.relative_to(root)).with_suffix(".png") for i, s in frames.items()}
                for cam, frames in media.items()
            }
            break
    return Capture("zju", root, annots, cams, media, masks, up_axis="+z")


def discover_colmap(root: Path, calib: Path | None = None) -> Capture:
    from dynahuman_tools.calib import read_colmap

    model = root / "sparse" / "0" if (root / "sparse" / "0").is_dir() else root / "sparse"
    _require(model, "sparse model folder sparse/0 (or sparse/)", "colmap")
    cams = read_colmap(model)
    media = camera_media(camera_entries(root / "images"))
    masks = mask_folders(root, ("masks", "mask"), list(media))
    return Capture("colmap", root, model, cams, media, masks, up_axis="unknown")


def discover_actorshq(root: Path, calib: Path | None = None) -> Capture:
    from dynahuman_tools.calib import read_actorshq

    csv = _require(root / "calibration.csv", "calibration file calibration.csv", "actorshq")
    cams = read_actorshq(csv)
    media = camera_media(camera_entries(root / "rgbs"))
    masks = mask_folders(root, ("masks",), list(media))
    return Capture("actorshq", root, csv, cams, media, masks, up_axis="unknown")


def discover_mvhumanpp(root: Path, calib: Path | None = None) -> Capture:
    from dynahuman_tools.calib import read_mvhumanpp

    cam_dir = _require(root / "cameras", "camera folder cameras/", "mvhumanpp")
    media = camera_media(camera_entries(root / "images"), plain_numbers_only=True)
    cams = read_mvhumanpp(cam_dir, image_sizes=first_sizes(media))
    masks = {}
    for name in ("masks", "fmask"):
        if (root / name).is_dir():
            masks = {
                c: list_frames(root / name / c, MASK_EXTS, plain_numbers_only=True)
                for c in media if (root / name / c).is_dir()
            }
            break
    return Capture("mvhumanpp", root, cam_dir, cams, media, masks, up_axis="unknown")


def discover_folders(root: Path, calib: Path | None = None) -> Capture:
    from dynahuman_tools.calib import read_calibration

    if calib is None:
        raise IngestError(
            "the 'folders' layout needs a calibration file", path=root,
            fix="pass --calib PATH (cameras.json, intri.yml, calibration.csv, annots.npy, a COLMAP model folder, ...)",
        )
    # A calibration kept inside SRC (cameras.json, sparse/) is not a camera.
    where = calib.resolve()
    inside = where.relative_to(root.resolve()).parts[:1] if where.is_relative_to(root.resolve()) else ()
    media = camera_media(camera_entries(root, exclude=("masks", "mask", *inside)))
    cams = read_calibration(calib, image_sizes=first_sizes(media))
    masks = mask_folders(root, ("masks", "mask"), list(media))
    return Capture("folders", root, Path(calib), cams, media, masks, up_axis="unknown", fps=_fps(media))


def _fps(media: dict[str, dict[int, Source]]) -> float | None:
    for frames in media.values():
        for s in frames.values():
            if s.is_video:
                with VideoFile(s.path) as v:
                    return float(v.fps)
            return None
    return None


LAYOUTS: dict[str, Callable[[Path, Path | None], Capture]] = {
    "easymocap": discover_easymocap,
    "zju": discover_zju,
    "colmap": discover_colmap,
    "actorshq": discover_actorshq,
    "mvhumanpp": discover_mvhumanpp,
    "folders": discover_folders,
}


def discover(src: str | Path, layout: str, *, calib: str | Path | None = None) -> Capture:
    """Find cameras, frames and masks of the capture in `src` laid out as `layout`."""
    if layout not in LAYOUTS:
        raise IngestError(
            f"unknown capture format '{layout}'",
            fix=f"use one of: {', '.join(LAYOUTS)}",
        )
    root = Path(src)
    if not root.is_dir():
        raise IngestError("the capture folder does not exist", path=root, fix="check the SRC path")
    return LAYOUTS[layout](root, None if calib is None else Path(calib))
