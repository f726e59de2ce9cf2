"""`ingest`: import a capture (any supported layout) into a dataset folder.

Everything is checked before anything is written — cameras, frames, image sizes, file
ends, masks, the background plates — so a bad capture leaves the output folder as it
was. Then `Dataset.create` writes the manifest and cameras, and one resumable stage
`ingest` writes images and masks. Its units are (camera, frame) for image captures
(`cam0/000012`) and runs of consecutive frames for video captures
(`cam0/000000-000099`): a video is decoded sequentially within a unit instead of
seeking for every frame.

Order of operations per frame: read (sRGB uint8) → mask at source resolution → undistort
(image bilinear, mask nearest; the written cameras then have zero distortion) → resize
(area filter; cameras via `Camera.resized`) → write image and mask atomically.
"""

from __future__ import annotations

from bisect import bisect_left, bisect_right
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from dynahuman_tools.camera import Camera
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import IngestError, UnitsFailedError
from dynahuman_tools.ingest import checks
from dynahuman_tools.ingest.layouts import LAYOUTS, Capture, Source, discover
from dynahuman_tools.ingest.masks import (
    MASK_METHODS,
    background_mask,
    chroma_mask,
    find_background_plate,
    read_mask_file,
)
from dynahuman_tools.ingest.media import file_format, image_size, read_image
from dynahuman_tools.ingest.video import VideoFile

STAGE = "ingest"
DEFAULT_FPS = 30.0
VIDEO_CHUNK = 100


# ---- option parsing ------------------------------------------------------------------


def parse_frame_range(spec: str | range | slice | None) -> slice | None:
    """`"a:b[:s]"` (any part optional), a `range` or a `slice` → slice over frame indices.

    Frames `a ≤ i < b` are kept, then every `s`-th of them (as `dyna` does everywhere).
    """
    if spec is None or isinstance(spec, slice):
        return spec
    if isinstance(spec, range):
        return slice(spec.start, spec.stop, spec.step)
    parts = str(spec).split(":")
    try:
        if len(parts) not in (2, 3):
            raise ValueError
        values = [int(p) if p.strip() else None for p in parts]
    except ValueError:
        raise IngestError(
            f"frame range {spec!r} is not START:STOP[:STEP]", fix="e.g. --frames 0:300:2 or --frames 10:"
        ) from None
    start, stop, step = (values + [None])[:3]
    if (step is not None and step <= 0) or (start is not None and start < 0):
        raise IngestError(f"frame range {spec!r} needs START ≥ 0 and STEP > 0", fix="e.g. --frames 0:300:2")
    return slice(start, stop, step)


def parse_resize(spec: str | int | tuple[int, int] | None) -> int | tuple[int, int] | None:
    """`1024` (longest side, never upscaled) or `"1024x768"` / `(1024, 768)` (exact size)."""
    if spec is None or isinstance(spec, tuple):
        return spec
    if isinstance(spec, int):
        value: int | tuple[int, int] = spec
    else:
        try:
            parts = [int(p) for p in str(spec).lower().split("x")]
        except ValueError:
            parts = []
        if len(parts) not in (1, 2):
            raise IngestError(f"--resize {spec!r} is not N or WxH", fix="e.g. --resize 1024 or --resize 1024x768")
        value = parts[0] if len(parts) == 1 else (parts[0], parts[1])
    if min(np.atleast_1d(value)) <= 0:
        raise IngestError(f"--resize {spec!r} must be positive", fix="e.g. --resize 1024")
    return value


def parse_color(spec: str | tuple[int, int, int] | None) -> tuple[int, int, int]:
    """`"0,255,0"` → (0, 255, 0); None → green."""
    if spec is None:
        return (0, 255, 0)
    try:
        values = tuple(int(v) for v in (spec.split(",") if isinstance(spec, str) else spec))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(0 <= v <= 255 for v in values):
        raise IngestError(f"key colour {spec!r} is not R,G,B in 0..255", fix="e.g. --chroma-key 0,255,0")
    return values  # type: ignore[return-value]


def output_size(cam: Camera, resize: int | tuple[int, int] | None) -> tuple[int, int]:
    """(width, height) written for `cam` under `resize`."""
    if resize is None:
        return cam.width, cam.height
    if isinstance(resize, tuple):
        return resize
    s = min(1.0, resize / max(cam.width, cam.height))
    return max(1, round(cam.width * s)), max(1, round(cam.height * s))


# ---- per-unit work (runs in worker processes) -------------------------------------------


@dataclass(frozen=True)
class FrameJob:
    """One frame of one camera: where its image and (copied) mask come from."""

    frame: int
    source: Source
    mask: Path | None


@dataclass(frozen=True)
class MaskSpec:
    """How masks are made: `copy`, `background`, `chroma` or `none`, with the method's settings.

    `threshold` overrides the method's default (background: RGB distance 30; chroma:
    hue–saturation distance 0.4).
    """

    method: str
    key_rgb: tuple[int, int, int] = (0, 255, 0)
    threshold: float | None = None

    def record(self, background_dir: str | Path | None) -> dict:
        """The manifest's `source.masks` entry."""
        out: dict = {"method": self.method}
        if self.method == "background":
            out["background_dir"] = str(Path(background_dir).resolve())
        if self.method == "chroma":
            out["key_rgb"] = list(self.key_rgb)
        if self.method in ("background", "chroma") and self.threshold is not None:
            out["threshold"] = self.threshold
        return out


@dataclass(frozen=True)
class CameraJob:
    """How one camera is converted: calibrated camera in, written camera out."""

    calibrated: Camera
    written: Camera
    undistort: bool
    plate: Path | None


CaptureKey = tuple[str, str, str | None]
_CAPTURES: dict[CaptureKey, Capture] = {}


def _capture(key: CaptureKey) -> Capture:
    """The discovered capture for (src, format, calib): the planning process's own, or
    discovered once per worker process (cheaper than sending every file path with every unit)."""
    if key not in _CAPTURES:
        _CAPTURES[key] = discover(key[0], key[1], calib=key[2])
    return _CAPTURES[key]


@dataclass
class IngestWork:
    """The unit function of the `ingest` stage: unit name → images + masks written.

    It is pickled with every unit sent to a worker, so it holds only per-camera data;
    a unit's frames are those of the dataset within the unit's span, and their files
    come from the capture, looked up again in the worker.
    """

    dataset: Dataset
    capture_key: CaptureKey
    cameras: dict[str, CameraJob]
    masks: MaskSpec
    image_ext: str
    jpeg_quality: int

    def __call__(self, unit: str) -> dict | None:
        camera, jobs = self.jobs(unit)
        coverage = {job.frame: self._write(camera, job, rgb) for job, rgb in zip(jobs, self._read(jobs))}
        info = {f"{kind}_masks": [f for f, c in coverage.items() if c == kind] for kind in ("empty", "full")}
        return {key: frames for key, frames in info.items() if frames} or None

    def jobs(self, unit: str) -> tuple[str, list[FrameJob]]:
        """The camera and frames of `unit` (`cam/000012` or `cam/000000-000099`)."""
        camera, span = unit.split("/", 1)
        first, _, last = span.partition("-")
        lo, hi = int(first), int(last or first)
        capture = _capture(self.capture_key)
        masks = capture.masks.get(camera, {}) if self.masks.method == "copy" else {}
        frames = self.dataset.frames
        frames = frames[bisect_left(frames, lo):bisect_right(frames, hi)]
        return camera, [FrameJob(f, capture.media[camera][f], masks.get(f)) for f in frames]

    def _read(self, jobs: list[FrameJob]):
        first = jobs[0].source
        if not first.is_video:
            for job in jobs:
                yield read_image(job.source.path)
            return
        wanted = {job.source.index for job in jobs}
        with VideoFile(first.path) as video:
            for index, rgb in video.frames(min(wanted), max(wanted) + 1):
                if index in wanted:
                    yield rgb

    def _write(self, camera: str, job: FrameJob, rgb: np.ndarray) -> str | None:
        """Convert and write one frame; return its mask's `mask_coverage`.

        A full mask is judged before undistortion, whose black border would hide it.
        """
        cj = self.cameras[camera]
        mask = self._mask(cj, job, rgb)
        full = mask is not None and bool(mask.all())
        unchanged = True
        if cj.undistort and cj.calibrated.has_distortion:
            unchanged = False
            m1, m2 = _undistort_maps(cj.calibrated)
            rgb = cv2.remap(rgb, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
            if mask is not None:
                mask = cv2.remap(mask.astype(np.uint8), m1, m2, cv2.INTER_NEAREST) > 0
        size = (cj.written.width, cj.written.height)
        if size != (rgb.shape[1], rgb.shape[0]):
            unchanged = False
            rgb = _resize(rgb, size)
            if mask is not None:
                mask = _resize(mask.astype(np.uint8) * 255, size) >= 128
        self.dataset.write_image(camera, job.frame, rgb, quality=self.jpeg_quality, ext=self.image_ext,
                                 encoded=self._copyable(job, unchanged))
        if mask is None:
            return None
        self.dataset.write_mask(camera, job.frame, mask)
        return "full" if full else mask_coverage(mask)

    def _copyable(self, job: FrameJob, unchanged: bool) -> bytes | None:
        """The source file's bytes when it can be stored as is: a JPEG (by its content, not
        its name) kept as JPEG with no resampling. Re-encoding would add a second round of
        JPEG error for nothing."""
        source = job.source
        if unchanged and not source.is_video and self.image_ext == ".jpg" and file_format(source.path) == "jpeg":
            return source.path.read_bytes()
        return None

    def _mask(self, cj: CameraJob, job: FrameJob, rgb: np.ndarray) -> np.ndarray | None:
        spec = self.masks
        threshold = {} if spec.threshold is None else {"threshold": spec.threshold}
        if spec.method == "copy":
            return read_mask_file(job.mask)
        if spec.method == "background":
            return background_mask(rgb, _plate(cj.plate), **threshold)
        if spec.method == "chroma":
            return chroma_mask(rgb, spec.key_rgb, **threshold)
        return None


def mask_coverage(mask: np.ndarray) -> str | None:
    """`empty` (no person pixel), `full` (every pixel is the person) or None for a [H, W] bool mask.

    Both are worth a warning: the person left the view, or the mask is wrong (inverted,
    thresholded badly, or a label map whose background is not 0).
    """
    if not mask.any():
        return "empty"
    return "full" if mask.all() else None


def _resize(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    shrink = size[0] < img.shape[1] or size[1] < img.shape[0]
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def _undistort_maps(cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    return _undistort_maps_cached(cam.K.tobytes(), cam.dist.tobytes(), cam.width, cam.height)


@lru_cache(maxsize=64)
def _undistort_maps_cached(K: bytes, dist: bytes, width: int, height: int):
    # Built once per camera and process: the map costs about as much as the remap itself.
    # Float maps, as `Camera.undistort_image` uses, so both give the same pixels.
    K_ = np.frombuffer(K).reshape(3, 3)
    return cv2.initUndistortRectifyMap(K_, np.frombuffer(dist), None, K_, (width, height), cv2.CV_32FC1)


@lru_cache(maxsize=64)
def _plate(path: Path) -> np.ndarray:
    return read_image(path)


# ---- planning ----------------------------------------------------------------------------


def _check_options(format: str, masks: str, image_format: str, jpeg_quality: int) -> None:
    if format not in LAYOUTS:
        raise IngestError(f"unknown capture format '{format}'", fix=f"use one of: {', '.join(LAYOUTS)}")
    if masks not in MASK_METHODS + ("auto",):
        raise IngestError(f"unknown mask method '{masks}'", fix=f"use one of: auto, {', '.join(MASK_METHODS)}")
    if image_format not in ("jpg", "png"):
        raise IngestError(f"unknown image format '{image_format}'", fix="use jpg or png")
    if not 1 <= jpeg_quality <= 100:
        raise IngestError(f"JPEG quality {jpeg_quality} is outside 1..100", fix="e.g. --jpeg-quality 95")


def _choose_frames(capture: Capture, cameras: list[str], frames: slice | None, allow_missing: bool) -> list[int]:
    window = None if frames is None else range(frames.start or 0, frames.stop if frames.stop is not None else 2**62)
    chosen = checks.select_frames(capture, cameras, window, allow_missing=allow_missing)
    return chosen[:: (frames.step or 1) if frames is not None else 1]


def _plates(capture: Capture, cameras: list[str], background_dir: str | Path | None) -> dict[str, Path]:
    if background_dir is None:
        raise IngestError(
            "--masks background needs the clean background plates", path=capture.root,
            fix="pass --background DIR holding <camera>.png (a frame of the empty scene) per camera",
        )
    plates = {c: find_background_plate(background_dir, c) for c in cameras}
    wrong = [
        f"{p} is {w}x{h}, camera '{c}' is {capture.cameras[c].width}x{capture.cameras[c].height}"
        for c, p in plates.items()
        for w, h in [image_size(p)]
        if (w, h) != (capture.cameras[c].width, capture.cameras[c].height)
    ]
    if wrong:
        raise IngestError(
            "background plate size differs from the camera — " + "; ".join(wrong), path=background_dir,
            fix="use plates taken by the same cameras at the capture resolution",
        )
    return plates


def unit_names(capture: Capture, cameras: list[str], frames: list[int], chunk: int) -> list[str]:
    """`cam/000012` per frame for image captures; `cam/000000-000099` runs for videos."""
    units = []
    for c in cameras:
        if capture.media[c][frames[0]].is_video:
            runs = [frames[k:k + chunk] for k in range(0, len(frames), chunk)]
            units += [f"{c}/{run[0]:06d}-{run[-1]:06d}" for run in runs]
        else:
            units += [f"{c}/{f:06d}" for f in frames]
    return units


def _up_axis(capture: Capture, cameras: dict[str, Camera]) -> str:
    """The source's up axis, or for sources without one the axis the cameras' "up" agrees on.

    Capture rigs stand upright: the mean of the cameras' up directions (−y image axis in
    world coordinates) is close to the world up axis.
    """
    if capture.up_axis != "unknown":
        return capture.up_axis
    up = np.mean([-c.R[1] for c in cameras.values()], axis=0)
    axis = int(np.argmax(np.abs(up)))
    return ("+" if up[axis] > 0 else "-") + "xyz"[axis]


def ingest(
    src: str | Path,
    dataset_root: str | Path,
    *,
    format: str,
    calib: str | Path | None = None,
    frames: str | range | slice | None = None,
    cameras: list[str] | None = None,
    allow_missing: bool = False,
    resize: str | int | tuple[int, int] | None = None,
    undistort: bool = False,
    jpeg_quality: int = 95,
    image_format: str = "jpg",
    masks: str = "auto",
    background_dir: str | Path | None = None,
    chroma_key: str | tuple[int, int, int] | None = None,
    mask_threshold: float | None = None,
    subject: str | None = None,
    fps: float | None = None,
    up_axis: str | None = None,
    workers: int = 1,
    executor=None,
    video_chunk: int = VIDEO_CHUNK,
    overwrite: bool = False,
    follow_symlinks: bool = False,
    wait: bool = False,
    progress: bool = True,
) -> Dataset:
    """Import the capture in `src` (layout `format`) into a dataset at `dataset_root`.

    Args:
        format: capture layout, one of `LAYOUTS` (see `layouts.py` for each).
        calib: calibration file for the `folders` layout (any `read_calibration` format).
        frames: `"start:stop:step"` over frame indices (default: all frames).
        cameras: subset of camera names (default: all).
        allow_missing: keep only frames every camera has instead of failing on gaps.
        resize: longest side in pixels (never upscales) or `"WxH"`; cameras follow.
        undistort: resample to zero distortion (masks with nearest neighbour).
        jpeg_quality, image_format: how images are written (`jpg` or `png`).
        masks: `auto` (copy if the capture has masks, else none), `copy`, `background`
            (needs `background_dir` with one clean plate per camera), `chroma`
            (`chroma_key` R,G,B, default green) or `none`; `mask_threshold` overrides
            the computed methods' threshold (see `MaskSpec`). A frame whose mask is empty
            or full is recorded (`empty_masks`, `full_masks`); a camera whose masks are all
            empty is an error.
        subject, fps, up_axis: manifest values (defaults: folder name, the videos' rate or
            30, the source's up axis or the one the cameras agree on).
        workers, executor: parallel units: a local pool of `workers` processes, or an
            `Executor` (see `dynahuman_tools.run`).
        video_chunk: frames per unit for video captures.
        overwrite: replace a different dataset already in `dataset_root`.
        follow_symlinks: read files the capture links to outside its folder (refused
            otherwise); linked files are counted in the source record (`symlinks`).
        wait: for another process ingesting into `dataset_root` (the stage lock
            `.locks/ingest.lock`), instead of failing.
    Returns:
        The dataset. Raises `IngestError` (or `CalibrationError`/`DatasetError`) naming
        the file and the fix; nothing is written unless every check passes. The dataset
        folder may be neither inside the capture nor around it.
    """
    from dynahuman_tools.run import run_stage, stage_lock

    _check_options(format, masks, image_format, jpeg_quality)
    checks.check_apart(src, dataset_root)
    frame_range = parse_frame_range(frames)
    size_spec = parse_resize(resize)
    capture = discover(src, format, calib=calib)
    chosen_cams = checks.select_cameras(capture, cameras)
    chosen = _choose_frames(capture, chosen_cams, frame_range, allow_missing)
    spec = MaskSpec(("copy" if capture.masks else "none") if masks == "auto" else masks,
                    parse_color(chroma_key), mask_threshold)
    read = checks.files_read(capture, chosen_cams, chosen, masks=spec.method == "copy")
    links = checks.check_symlinks(capture, read, follow=follow_symlinks)
    checks.check_media(capture, chosen_cams, chosen)
    if spec.method == "copy":
        checks.check_mask_files(capture, chosen_cams, chosen)
    plates = _plates(capture, chosen_cams, background_dir) if spec.method == "background" else {}
    jobs = _camera_jobs(capture, chosen_cams, size_spec, undistort, plates)
    written = {c: j.written for c, j in jobs.items()}
    source = {
        "format": format,
        "path": str(Path(src).resolve()),
        "calibration": str(capture.calibration.resolve()),
        "frames": None if frame_range is None else _slice_text(frame_range),
        "cameras": chosen_cams if cameras is not None else None,
        "resize": size_spec,
        "undistort": bool(undistort),
        "image_format": image_format,
        "jpeg_quality": jpeg_quality if image_format == "jpg" else None,
        "masks": spec.record(background_dir),
        # Only when there are links: a dataset ingested before links were counted must
        # compare equal to its re-run.
        **({"symlinks": links} if links else {}),
    }
    manifest = dict(subject=subject or Path(src).resolve().name, fps=fps or capture.fps or DEFAULT_FPS,
                    frames=chosen, cameras=written, source=source,
                    up_axis=up_axis or _up_axis(capture, written))
    # The lock lives in the dataset folder and creates it: the folder and the manifest
    # values are checked first, so a refused ingest leaves no folder behind.
    Dataset.check_new(dataset_root, **manifest, overwrite=overwrite)
    # Every check has passed: from here on, files are written, by one process at a time.
    with stage_lock(Path(dataset_root), STAGE, wait=wait):
        dataset = Dataset.create(dataset_root, **manifest, overwrite=overwrite)
        capture_key = (str(src), format, None if calib is None else str(calib))
        _CAPTURES[capture_key] = capture
        work = IngestWork(dataset, capture_key, jobs, spec, "." + image_format, jpeg_quality)
        units = unit_names(capture, chosen_cams, chosen, video_chunk)
        report = run_stage(dataset, STAGE, units, work, params=source, executor=executor,
                           workers=workers, description=f"ingest {format}", progress=progress)
    if report.failed:
        first = "; ".join(f"{u}: {r}" for u, r in sorted(report.failed.items())[:3])
        raise UnitsFailedError(
            f"{len(report.failed)} of {len(units)} units failed ({first})", path=Path(src),
            fix="fix the files named above and run the same command again (finished units are kept)",
        )
    if spec.method != "none":
        checks.check_not_all_empty(empty_masks(dataset), {c: len(chosen) for c in chosen_cams},
                                   dataset.root / "masks",
                                   rerun="then re-run with --overwrite (the images are written)")
    return dataset


def _camera_jobs(
    capture: Capture, cameras: list[str], resize, undistort: bool, plates: dict[str, Path]
) -> dict[str, CameraJob]:
    """Per camera: the calibrated camera and the one written (undistorted, resized)."""
    jobs = {}
    for c in cameras:
        cal = capture.cameras[c]
        base = cal.undistorted() if undistort else cal
        w, h = output_size(cal, resize)
        written = base.resized(w, h) if (w, h) != (cal.width, cal.height) else base
        jobs[c] = CameraJob(cal, written, undistort, plates.get(c))
    return jobs


def _slice_text(s: slice) -> str:
    return ":".join("" if v is None else str(v) for v in (s.start, s.stop, s.step))


def empty_masks(dataset: Dataset) -> dict[str, list[int]]:
    """Camera → frames whose written mask has no person pixel, from the ingest records."""
    return _recorded_frames(dataset, "empty_masks")


def full_masks(dataset: Dataset) -> dict[str, list[int]]:
    """Camera → frames whose mask covers the whole image, from the ingest records."""
    return _recorded_frames(dataset, "full_masks")


def _recorded_frames(dataset: Dataset, key: str) -> dict[str, list[int]]:
    record = dataset.stage(STAGE) or {}
    out: dict[str, list[int]] = {}
    for unit, info in (record.get("unit_info") or {}).items():
        if info and info.get(key):
            out.setdefault(unit.split("/", 1)[0], []).extend(info[key])
    return {c: sorted(f) for c, f in sorted(out.items())}
