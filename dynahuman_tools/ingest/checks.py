"""Checks a discovered capture must pass before ingest writes a single file.

Each check collects every problem of its kind (all cameras, all frames) and raises one
`IngestError` listing them, so a user fixes a capture in one round instead of one file
per run. All checks read headers, file tails and link targets only, except the mask
check, which decodes the (small) mask files to find cameras whose masks are all empty.
"""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import numpy as np

from dynahuman_tools.errors import IngestError
from dynahuman_tools.ingest.layouts import Capture, Source
from dynahuman_tools.ingest.masks import read_mask_file
from dynahuman_tools.ingest.media import check_complete, image_size
from dynahuman_tools.ingest.video import VideoFile

_MAX_LISTED = 8


def _listing(items: list[str]) -> str:
    shown = items[:_MAX_LISTED]
    more = f"; … and {len(items) - _MAX_LISTED} more" if len(items) > _MAX_LISTED else ""
    return "; ".join(shown) + more


def _ranges(frames: list[int]) -> str:
    """[1, 2, 3, 7] → '1-3, 7' (frame lists can be long)."""
    out, i = [], 0
    while i < len(frames):
        j = i
        while j + 1 < len(frames) and frames[j + 1] == frames[j] + 1:
            j += 1
        out.append(str(frames[i]) if i == j else f"{frames[i]}-{frames[j]}")
        i = j + 1
    return ", ".join(out)


def check_apart(src: str | Path, output: str | Path) -> None:
    """The dataset folder must lie neither inside the capture nor around it.

    A dataset inside its capture becomes part of it (a folder in `images/` or in a
    `folders` capture looks like a camera), so every later ingest of the capture fails;
    a capture inside the dataset folder is deleted when the dataset is replaced.
    """
    capture, dataset = Path(src).resolve(), Path(output).resolve()
    if dataset.is_relative_to(capture):
        raise IngestError(
            f"the dataset folder {dataset} is inside the capture {capture}: its files would "
            "become part of the capture and break every later ingest of it",
            fix="write the dataset to a folder outside the capture, e.g. next to it",
        )
    if capture.is_relative_to(dataset):
        raise IngestError(
            f"the capture {capture} is inside the dataset folder {dataset}: replacing the "
            "dataset (--overwrite) would delete it",
            fix="move the capture out of that folder, or write the dataset to another folder",
        )


def files_read(capture: Capture, cameras: list[str], frames: list[int], *, masks: bool) -> list[Path]:
    """Every file of the capture ingest reads for `cameras` × `frames`: images or videos, the
    mask files when `masks` (missing ones are `check_mask_files`' to report), and the
    calibration when it lies in the capture folder."""
    files = {capture.media[c][i].path for c in cameras for i in frames}
    if masks:
        files |= {capture.masks[c][i] for c in cameras if c in capture.masks
                  for i in frames if i in capture.masks[c]}
    if Path(os.path.abspath(capture.calibration)).is_relative_to(os.path.abspath(capture.root)):
        files.add(capture.calibration)
    return sorted(files)


def check_symlinks(capture: Capture, files: list[Path], *, follow: bool) -> dict[str, int]:
    """Count the `files` reached through a symlink; refuse those outside the capture unless `follow`.

    Returns `{"files": linked, "outside": outside}` for the dataset's source record (empty
    when no file is linked): a dataset then tells where its pixels really came from. A file
    is outside when its real location is not under the capture folder's real location,
    whether a symlink or a `..` in a path the capture lists leads there.
    """
    root, real_root = capture.root, capture.root.resolve()
    linked, outside = 0, []
    for path in files:
        real = path.resolve()
        linked += real != Path(os.path.normpath(real_root / os.path.relpath(path, root)))
        if not real.is_relative_to(real_root):
            outside.append(f"{path} → {real}")
    if outside and not follow:
        raise IngestError(
            f"{len(outside)} file(s) the capture uses lie outside it — " + _listing(outside),
            path=capture.root,
            fix="copy those files into the capture, or pass --follow-symlinks to read them where they are",
        )
    return {"files": linked, "outside": len(outside)} if linked or outside else {}


def check_camera_sets(capture: Capture) -> None:
    """The calibration and the image/video folders must name the same cameras."""
    calib, media = set(capture.cameras), set(capture.media)
    if calib == media:
        return
    only_calib, only_media = sorted(calib - media), sorted(media - calib)
    parts = []
    if only_calib:
        parts.append(f"in the calibration but without images: {', '.join(only_calib)}")
    if only_media:
        parts.append(f"with images but not in the calibration: {', '.join(only_media)}")
    raise IngestError(
        "cameras differ between calibration and images — " + "; ".join(parts),
        path=capture.calibration,
        fix="add the missing cameras' images or calibration, or pick the cameras to ingest "
        "with --cameras (only cameras present in both can be chosen)",
    )


def select_cameras(capture: Capture, cameras: list[str] | None) -> list[str]:
    """The cameras to ingest, in calibration order; unknown names are an error."""
    both = [c for c in capture.cameras if c in capture.media]
    if cameras is None:
        check_camera_sets(capture)
        return both
    unknown = [c for c in cameras if c not in both]
    if unknown:
        raise IngestError(
            f"--cameras names {', '.join(unknown)}, not in this capture",
            path=capture.calibration,
            fix=f"choose among: {', '.join(both)}",
        )
    return [c for c in both if c in cameras]


def select_frames(
    capture: Capture, cameras: list[str], frames: range | None, *, allow_missing: bool = False
) -> list[int]:
    """The frame indices to ingest: every selected camera must have every frame.

    A frame is expected when at least half the cameras have it; a camera lacking an
    expected frame is "missing" it, a camera with an unexpected one has an "extra" frame.
    With `allow_missing`, the frames all cameras share are kept instead.
    """
    per_cam = {
        c: {i for i in capture.media[c] if frames is None or i in frames} for c in cameras
    }
    counts = Counter(i for s in per_cam.values() for i in s)
    if allow_missing:
        common = sorted(i for i, n in counts.items() if n == len(cameras))
        if common:
            return common
    expected = {i for i, n in counts.items() if 2 * n >= len(cameras)}
    problems = []
    for c in cameras:
        missing, extra = sorted(expected - per_cam[c]), sorted(per_cam[c] - expected)
        if missing:
            problems.append(f"camera '{c}' is missing frames {_ranges(missing)}")
        if extra:
            problems.append(f"camera '{c}' has extra frames {_ranges(extra)}")
    if problems:
        raise IngestError(
            "cameras do not have the same frames — " + _listing(problems),
            path=capture.root,
            fix="add or remove the listed frame files, limit the range with --frames, "
            "or keep only the frames all cameras share with --allow-missing",
        )
    if not expected:
        what = "in the range given with --frames" if frames is not None else "at all"
        raise IngestError(
            f"no frames to ingest {what}", path=capture.root,
            fix="check --frames START:STOP:STEP against the frame numbers in the file names",
        )
    return sorted(expected)


def _size_of(src: Source, video_sizes: dict[Path, tuple[int, int]]) -> tuple[int, int]:
    if not src.is_video:
        return image_size(src.path)
    if src.path not in video_sizes:
        with VideoFile(src.path) as v:
            video_sizes[src.path] = (v.width, v.height)
    return video_sizes[src.path]


def check_media(capture: Capture, cameras: list[str], frames: list[int]) -> None:
    """Every frame's file exists, is not cut short, and has its camera's calibrated size."""
    video_sizes: dict[Path, tuple[int, int]] = {}
    mismatches = []
    for c in cameras:
        cam = capture.cameras[c]
        for i in frames:
            src = capture.media[c][i]
            if not (src.is_video or src.path.is_file()):
                raise IngestError(
                    f"camera '{c}' frame {i}: image file not found", path=src.path,
                    fix="check the image list of the calibration against the files on disk",
                )
            size = _size_of(src, video_sizes)
            if not src.is_video:
                check_complete(src.path)
            if size != (cam.width, cam.height):
                mismatches.append(
                    f"camera '{c}': {src.path} is {size[0]}x{size[1]}, "
                    f"calibration says {cam.width}x{cam.height}"
                )
    if mismatches:
        raise IngestError(
            "image size differs from the calibration — " + _listing(mismatches),
            path=capture.calibration,
            fix="check that the calibration file belongs to these images; if the images were "
            "resized after calibrating, ingest the original-size images (--resize scales the "
            "output and the cameras together) or rescale the calibration to the image size",
        )


def check_mask_files(
    capture: Capture, cameras: list[str], frames: list[int]
) -> dict[str, list[int]]:
    """Check the capture's masks for copying; return camera → frames whose mask is empty.

    Every frame needs a mask of its image's size. A camera whose masks are *all* empty is
    an error (a wrong folder or inverted masks); single empty masks (the person left the
    view) are returned so ingest can record them.
    """
    no_masks = [c for c in cameras if c not in capture.masks]
    if no_masks:
        raise IngestError(
            f"no mask folder for cameras {', '.join(no_masks)}", path=capture.root,
            fix="add the masks, or choose --masks none|background|chroma",
        )
    missing = []
    for c in cameras:
        lacking = [i for i in frames if i not in capture.masks[c] or not capture.masks[c][i].is_file()]
        if lacking:
            missing.append(f"camera '{c}' frames {_ranges(lacking)}")
    if missing:
        raise IngestError(
            "masks are missing — " + _listing(missing), path=capture.root,
            fix="add the missing mask files, or choose --masks none|background|chroma",
        )
    empty: dict[str, list[int]] = {}
    bad_size = []
    for c in cameras:
        cam = capture.cameras[c]
        for i in frames:
            path = capture.masks[c][i]
            check_complete(path)
            mask = read_mask_file(path)
            if mask.shape != (cam.height, cam.width):
                bad_size.append(f"{path} is {mask.shape[1]}x{mask.shape[0]}, "
                                f"images are {cam.width}x{cam.height}")
            elif not np.any(mask):
                empty.setdefault(c, []).append(i)
    if bad_size:
        raise IngestError(
            "mask size differs from the image size — " + _listing(bad_size), path=capture.root,
            fix="masks must have the resolution of their images; re-export them at that size",
        )
    check_not_all_empty(empty, {c: len(frames) for c in cameras}, capture.root)
    return empty


def check_not_all_empty(
    empty: dict[str, list[int]], n_frames: dict[str, int], where: Path, rerun: str = ""
) -> None:
    """Raise if some camera has an empty mask in every frame."""
    all_empty = [c for c, f in empty.items() if len(f) == n_frames[c]]
    if all_empty:
        raise IngestError(
            f"every mask of camera(s) {', '.join(all_empty)} is empty (no person pixel)",
            path=where,
            fix="check the mask folder belongs to these cameras and that person pixels are "
            "non-zero; for computed masks adjust --mask-threshold, the plates or the key colour"
            + (f", {rerun}" if rerun else ""),
        )
