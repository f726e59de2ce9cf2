"""`evaluate`: the paper's comparison table of rendered methods against a reference capture.

Inputs: a reference dataset (DESIGN.md) and, per method, a render folder
`<dir>/<camera>/%06d.png` (full-resolution, undistorted, black background: what
`dyna dynamize` writes under `renders/<method>` and `dyna render-ggd` writes).

Protocol (PAPER.md "Evaluation protocol", sizes configurable):

- Reference pixels: the dataset image and mask, undistorted with the camera; the image is
  set to black outside the mask (the renders' background).
- Frames: the reference frames that any method rendered; every method must have all of
  them (a missing file is an error that names it).
- Reconstruction (PSNR, SSIM, LPIPS): every `frame_step`-th frame × `views` cameras evenly
  spaced in the dataset's camera order among those every method rendered. Each image pair
  is compared on a *subject crop*: the reference mask's bounding box grown by 10 % per side
  (at least 64 px, inside the image) at native resolution, so the black background, which
  every method gets right, does not inflate PSNR/SSIM. Per-image values are averaged.
- Generative (SWD, ST-SWD, FID, FVD): all frames of one frontal camera, cut to square
  subject-centred crops (side = the largest mask box side over the frames + 10 %, centred
  on each frame's box, black outside the image) resized to `crop`². The frontal camera is
  the one whose direction from the subject is closest to the subject's facing direction,
  from the root rotation in the dataset's `track/body.npz` (averaged over the frames) and
  the body model's canonical facing; without a tracking result the first common camera is
  used and the table says so.
  - SWD and ST-SWD (`swd.py`, no weights: always computed): the sliced Wasserstein distance
    × 10³ of Laplacian-pyramid patches of the method's crops to the reference's (Karras et
    al. 2018; levels `crop` … 16 px), per frame (SWD: appearance, detail sharpness, colour)
    and on 3-frame space-time patches with their frame-to-frame changes (ST-SWD: wrong,
    frozen or jittering motion), normalised by the reference's statistics; the mean over
    levels is the column, the per-level values are in eval.json's `swd_levels`.
  - FID and FVD need detector files; a metric whose file is not given is skipped with a note.

Outputs: `out/eval.json` and `out/eval.md` (written atomically).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from avatardyn_models.metrics import generative, swd
from avatardyn_models.metrics.image import psnr, ssim
from avatardyn_models.metrics.lpips import load_lpips
from dynahuman_tools.camera import Camera
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import DynaError
from dynahuman_tools.io import write_json, write_text

METRICS = {  # key: (label, higher is better, decimals)
    "psnr": ("PSNR↑", True, 2),
    "ssim": ("SSIM↑", True, 3),
    "lpips": ("LPIPS↓", False, 3),
    "fid": ("FID↓", False, 2),
    "fvd": ("FVD↓", False, 2),
    "swd": ("SWD↓", False, 2),
    "st_swd": ("ST-SWD↓", False, 2),
}
ST_SWD_FRAMES = 3
CROP_MARGIN = 0.1
MIN_CROP = 64
_RENDER_FIX = "render every camera and frame of the reference (`dyna dynamize` / `dyna render-ggd`)"

Progress = Callable[[str, int, int], None]


@dataclass
class EvalTable:
    """One row per method: metric key → value (None: not computed), plus the protocol used."""

    rows: dict[str, dict[str, float | None]]
    columns: list[str]
    labels: dict[str, str]
    protocol: dict
    notes: list[str] = field(default_factory=list)
    per_camera: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)
    swd_levels: dict[str, dict[str, list[float]]] = field(default_factory=dict)

    def to_json(self) -> dict:
        """JSON-ready dict; an infinite PSNR (identical images) is the string "inf"."""
        return {
            "columns": [{"key": k, "label": self.labels[k]} for k in self.columns],
            "methods": {
                m: {k: _jsonable(v) for k, v in row.items()} for m, row in self.rows.items()
            },
            "per_camera": {
                m: {c: {k: _jsonable(v) for k, v in vals.items()} for c, vals in cams.items()}
                for m, cams in self.per_camera.items()
            },
            "swd_levels": self.swd_levels,
            "protocol": self.protocol,
            "notes": self.notes,
        }

    def cell(self, method: str, key: str) -> str:
        """The table text of one value: '–' when not computed, '∞' for infinite PSNR."""
        value = self.rows[method].get(key)
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return "–"
        if math.isinf(value):
            return "∞"
        return f"{value:.{METRICS[key][2]}f}" if key in METRICS else f"{value:.4g}"

    def to_markdown(self) -> str:
        head = ["Method"] + [self.labels[k] for k in self.columns]
        lines = ["| " + " | ".join(head) + " |", "|---" + "|---:" * len(self.columns) + "|"]
        lines += [
            "| " + " | ".join([m] + [self.cell(m, k) for k in self.columns]) + " |"
            for m in self.rows
        ]
        p = self.protocol
        lines += [
            "",
            f"Reference: `{p['reference']}`.",
            "",
            f"- Reconstruction (PSNR, SSIM, LPIPS): {len(p['frames'])} frames (frame step "
            f"{p['frame_step']}) × cameras {', '.join(p['cameras'])}, on subject crops "
            "(reference mask box + 10 % per side, native resolution); reference undistorted, "
            "black outside its mask.",
        ]
        if p.get("generative_camera"):
            lines.append(
                f"- Generative (SWD, ST-SWD, FID, FVD): camera {p['generative_camera']} "
                f"({p['generative_camera_choice']}), {len(p['generative_frames'])} frames, "
                f"subject-centred {p['crop']}² crops; SWD and ST-SWD ×10³, the mean over "
                f"pyramid levels {p['crop']}…{p['swd']['levels'][-1][0]} px "
                f"({p['swd']['st_frames']}-frame windows for ST-SWD)."
            )
        lines += [f"- {n}" for n in self.notes]
        return "\n".join(lines) + "\n"


def _jsonable(v):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return None
    return "inf" if math.isinf(v) else float(v)


def evaluate(
    reference_dataset: str | Path,
    methods: dict[str, Path],
    out: str | Path,
    *,
    frame_step: int = 10,
    views: int = 4,
    cameras: list[str] | None = None,
    generative_camera: str | None = None,
    crop: int = 512,
    frames: list[int] | None = None,
    lpips_weights: Path | list[Path] | None = None,
    inception: Path | None = None,
    i3d: Path | None = None,
    fvd_clip: int = generative.FVD_CLIP,
    extra: dict[str, dict[str, float]] | None = None,
    progress: Progress | None = None,
) -> EvalTable:
    """Compare each method's renders with the reference (module docstring) and write the table.

    methods: name → render folder. cameras: reconstruction cameras (default `views` evenly
    spaced). frames: candidate frames (default: the reference frames any method rendered).
    extra: method → {column: value} appended as columns (e.g. dynamics energy).
    progress(step, done, total) is called after each evaluated image.
    """
    if crop < swd.MIN_SIZE:
        raise DynaError(
            f"crop {crop} px is too small for SWD", fix=f"use a crop of at least {swd.MIN_SIZE} px"
        )
    ds = Dataset.open(reference_dataset)
    methods = {name: Path(folder) for name, folder in methods.items()}
    _check_methods(methods, extra)
    common = _common_cameras(ds, methods)
    recon_cams = _recon_cameras(common, views, cameras, methods)
    all_frames = _rendered_frames(ds, methods, recon_cams[0], frames)
    recon_frames = all_frames[:: max(1, int(frame_step))]
    if generative_camera:
        gen_cam, how = generative_camera, "given"
    else:
        gen_cam, how = _frontal_camera(ds, common, all_frames)
    if gen_cam not in common:
        raise DynaError(
            f"generative camera {gen_cam!r} is not rendered by every method "
            f"(common cameras: {', '.join(common)})",
            fix="choose one of the common cameras",
        )
    # Every file and weight is checked before the long work starts.
    _check_renders(
        methods,
        [(c, f) for c in recon_cams for f in recon_frames] + [(gen_cam, f) for f in all_frames],
    )
    lpips_model = None if lpips_weights is None else load_lpips(lpips_weights)
    notes = [] if lpips_model else ["LPIPS skipped: no --lpips-weights file given."]
    gen_notes, detectors = _detectors(inception, i3d, len(all_frames), fvd_clip)
    notes += gen_notes
    if len(all_frames) < ST_SWD_FRAMES:
        notes.append(f"ST-SWD skipped: {len(all_frames)} frames; it needs at least {ST_SWD_FRAMES}.")

    per_image, per_camera = _reconstruction(
        ds, methods, recon_cams, recon_frames, lpips_model, progress
    )
    rows = {
        m: {k: None for k in METRICS} | {k: _mean(v) for k, v in vals.items()}
        for m, vals in per_image.items()
    }
    generative_rows, swd_levels = _generative(
        ds, methods, gen_cam, all_frames, crop, detectors, fvd_clip, progress
    )
    for m, values in generative_rows.items():
        rows[m].update(values)
    extra_cols = _add_extra(rows, extra)

    protocol = {
        "reference": str(Path(reference_dataset)),
        "methods": {m: str(p) for m, p in methods.items()},
        "frames": recon_frames,
        "frame_step": int(frame_step),
        "cameras": recon_cams,
        "reconstruction_crop": f"reference mask box + {CROP_MARGIN:.0%} per side, "
        f">= {MIN_CROP} px, native resolution",
        "generative_camera": gen_cam,
        "generative_camera_choice": how,
        "generative_frames": all_frames,
        "crop": int(crop),
        "fvd_clip": int(fvd_clip),
        "swd": {"patch": swd.PATCH, "per_level": swd.PER_LEVEL, "directions": swd.DIRECTIONS,
                "repeats": swd.REPEATS, "seed": 0, "st_frames": ST_SWD_FRAMES,
                "levels": [list(size) for size in swd.pyramid_sizes((crop, crop))]},
        "lpips_weights": None
        if lpips_weights is None
        else [str(p) for p in _as_list(lpips_weights)],
        "lpips_net": None if lpips_model is None else lpips_model.net,
        "inception": None if inception is None else str(inception),
        "i3d": None if i3d is None else str(i3d),
    }
    labels = {k: METRICS[k][0] for k in METRICS} | {k: k for k in extra_cols}
    table = EvalTable(
        rows, list(METRICS) + extra_cols, labels, protocol, notes, per_camera, swd_levels
    )
    out = Path(out)
    write_json(out / "eval.json", table.to_json())
    write_text(out / "eval.md", table.to_markdown())
    return table


def _as_list(paths: Path | list[Path]) -> list[Path]:
    return [Path(paths)] if isinstance(paths, (str, Path)) else [Path(p) for p in paths]


def _mean(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def _check_methods(methods: dict[str, Path], extra: dict | None) -> None:
    if not methods:
        raise DynaError("no method to evaluate", fix="pass at least one --method NAME=RENDER_DIR")
    for name, folder in methods.items():
        if not folder.is_dir():
            raise DynaError(
                f"render folder of method '{name}' not found",
                path=folder,
                fix="pass --method NAME=OUT/renders/NAME of a `dyna dynamize` output",
            )
    unknown = sorted(set(extra or {}) - set(methods))
    if unknown:
        raise DynaError(
            f"extra columns given for unknown methods {unknown}",
            fix=f"use the method names {sorted(methods)}",
        )


def _common_cameras(ds: Dataset, methods: dict[str, Path]) -> list[str]:
    """Dataset cameras (in dataset order) with a render folder in every method."""
    common = [
        c for c in ds.camera_names if all((folder / c).is_dir() for folder in methods.values())
    ]
    if not common:
        found = "; ".join(
            f"{m}: {sorted(p.name for p in f.iterdir() if p.is_dir())[:4] or 'none'}"
            for m, f in methods.items()
        )
        raise DynaError(
            f"no camera of the reference ({', '.join(ds.camera_names[:6])}, ...) has a "
            f"render folder in every method ({found})",
            path=ds.root,
            fix="render the methods with the reference dataset's cameras",
        )
    return common


def _recon_cameras(
    common: list[str], views: int, cameras: list[str] | None, methods: dict[str, Path]
) -> list[str]:
    if cameras:
        for c in cameras:
            if c not in common:
                missing = next((f / c for f in methods.values() if not (f / c).is_dir()), c)
                raise DynaError(
                    f"camera {c!r} is not rendered by every method (or not in the reference)",
                    path=missing,
                    fix=_RENDER_FIX,
                )
        return list(cameras)
    n = max(1, min(int(views), len(common)))
    return [common[(i * len(common)) // n] for i in range(n)]


def _rendered_frames(
    ds: Dataset, methods: dict[str, Path], camera: str, frames: list[int] | None
) -> list[int]:
    candidates = ds.frames if frames is None else [f for f in ds.frames if f in set(frames)]
    if not candidates:
        raise DynaError(
            f"none of the frames {sorted(frames)[:5]} is in the reference "
            f"({ds.frames[0]}..{ds.frames[-1]})",
            path=ds.root,
            fix="choose frames the reference dataset has",
        )
    found = [
        f
        for f in candidates
        if any((m / camera / f"{f:06d}.png").is_file() for m in methods.values())
    ]
    if not found:
        raise DynaError(
            f"no render of the reference's frames {candidates[0]}..{candidates[-1]} in "
            f"camera {camera!r} of any method (expected %06d.png)",
            path=next(iter(methods.values())) / camera,
            fix=_RENDER_FIX,
        )
    return found


def _check_renders(methods: dict[str, Path], views: list[tuple[str, int]]) -> None:
    """DynaError naming the first render file that is missing."""
    for folder in methods.values():
        for camera, frame in views:
            path = folder / camera / f"{frame:06d}.png"
            if not path.is_file():
                raise DynaError(
                    f"render of camera '{camera}' frame {frame} is missing",
                    path=path,
                    fix=_RENDER_FIX,
                )


def reference_view(ds: Dataset, camera: Camera, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """[H, W, 3] uint8 undistorted reference image, black outside its [H, W] bool mask."""
    image = camera.undistort_image(ds.read_image(camera.name, frame))
    mask = camera.undistort_image(ds.read_mask(camera.name, frame).astype(np.uint8) * 255) >= 128
    return np.where(mask[..., None], image, 0).astype(np.uint8), mask


def read_render(path: Path, camera: Camera) -> np.ndarray:
    """[H, W, 3] uint8 RGB render; DynaError naming the file if missing, corrupt or mis-sized."""
    if not path.is_file():
        raise DynaError(
            f"render of camera '{camera.name}' frame {int(path.stem)} is missing",
            path=path,
            fix=_RENDER_FIX,
        )
    bgr = cv2.imdecode(np.fromfile(path, dtype=np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DynaError(
            "cannot decode the render (truncated or not an image)", path=path, fix=_RENDER_FIX
        )
    if bgr.shape[:2] != (camera.height, camera.width):
        raise DynaError(
            f"render is {bgr.shape[1]}x{bgr.shape[0]} but the reference camera "
            f"'{camera.name}' is {camera.width}x{camera.height}",
            path=path,
            fix="render at full resolution (no --scale) with the reference's cameras",
        )
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def subject_box(mask: np.ndarray) -> tuple[int, int, int, int]:
    """(y0, y1, x0, x1) of the mask's bounding box + CROP_MARGIN per side, at least MIN_CROP
    pixels per side where the image allows, clipped to the image; the whole image if empty."""
    H, W = mask.shape
    ys, xs = np.nonzero(mask)
    if len(ys) == 0:
        return 0, H, 0, W

    def grow(lo: int, hi: int, size: int) -> tuple[int, int]:
        half = max((hi - lo) * (1 + 2 * CROP_MARGIN), MIN_CROP) / 2
        centre = (lo + hi) / 2
        a = int(max(0, math.floor(centre - half)))
        b = int(min(size, math.ceil(centre + half)))
        return a, b

    y0, y1 = grow(ys.min(), ys.max() + 1, H)
    x0, x1 = grow(xs.min(), xs.max() + 1, W)
    return y0, y1, x0, x1


def _to_tensor(images: list[np.ndarray]) -> torch.Tensor:
    return torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float() / 255.0


def _reconstruction(ds, methods, cams, frames, lpips_model, progress):
    """Per-image PSNR/SSIM/LPIPS on subject crops; also per-camera means."""
    keys = ["psnr", "ssim"] + (["lpips"] if lpips_model is not None else [])
    values = {m: {k: [] for k in keys} for m in methods}
    per_cam = {m: {c: {k: [] for k in keys} for c in cams} for m in methods}
    total, done = len(cams) * len(frames), 0
    for cam_name in cams:
        camera = ds.cameras[cam_name].undistorted()
        for frame in frames:
            ref, mask = reference_view(ds, ds.cameras[cam_name], frame)
            y0, y1, x0, x1 = subject_box(mask)
            renders = [
                read_render(folder / cam_name / f"{frame:06d}.png", camera)[y0:y1, x0:x1]
                for folder in methods.values()
            ]
            a = _to_tensor([ref[y0:y1, x0:x1]] * len(renders))
            b = _to_tensor(renders)
            scores = {"psnr": psnr(a, b), "ssim": ssim(a, b)}
            if lpips_model is not None:
                with torch.inference_mode():
                    scores["lpips"] = lpips_model(a, b)
            for i, m in enumerate(methods):
                for k in keys:
                    values[m][k].append(float(scores[k][i]))
                    per_cam[m][cam_name][k].append(float(scores[k][i]))
            done += 1
            if progress:
                progress("reconstruction", done, total)
    per_camera = {
        m: {c: {k: _mean(v) for k, v in d.items()} for c, d in cams_.items()}
        for m, cams_ in per_cam.items()
    }
    return values, per_camera


def _axis_vector(axis: str) -> np.ndarray:
    """'-y' → [0, -1, 0]."""
    v = np.zeros(3)
    v["xyz".index(axis[-1])] = -1.0 if axis.startswith("-") else 1.0
    return v


def _frontal_camera(ds: Dataset, names: list[str], frames: list[int]) -> tuple[str, str]:
    """The camera most facing the subject (module docstring) and how it was chosen."""
    path = ds.root / "track" / "body.npz"
    if not path.is_file():
        return names[0], "first common camera: no track/body.npz tells the subject's facing"
    from scipy.spatial.transform import Rotation

    from dynahuman_tools.body.anny_backend import AnnyBodyModel
    from dynahuman_tools.body.smplx_backend import SmplxBodyModel
    from dynahuman_tools.track.io import read_track_result

    track = read_track_result(path)
    facing = {"anny": AnnyBodyModel.facing, "smplx": SmplxBodyModel.facing}.get(track.body_model)
    if facing is None:
        return names[0], f"first common camera: unknown body model {track.body_model!r} in {path}"
    rows = np.isin(track.frames, frames)
    rows = rows if rows.any() else np.ones(len(track.frames), bool)
    forward = (
        Rotation.from_rotvec(track.pose[rows, 0].astype(np.float64))
        .apply(_axis_vector(facing))
        .mean(0)
    )
    subject = track.transl[rows].astype(np.float64).mean(0)

    def score(name: str) -> float:
        to_cam = ds.cameras[name].center - subject
        return float(to_cam @ forward / (np.linalg.norm(to_cam) * np.linalg.norm(forward) + 1e-12))

    return max(names, key=score), "most facing the subject (track/body.npz root rotation)"


def square_crop(image: np.ndarray, centre: tuple[float, float], side: int, size: int) -> np.ndarray:
    """[H, W, 3] → [size, size, 3] square of `side` px centred at (y, x), black outside."""
    top, left = int(round(centre[0] - side / 2)), int(round(centre[1] - side / 2))
    canvas = np.zeros((side, side, 3), np.uint8)
    H, W = image.shape[:2]
    y0, y1, x0, x1 = max(top, 0), min(top + side, H), max(left, 0), min(left + side, W)
    if y1 > y0 and x1 > x0:
        canvas[y0 - top : y1 - top, x0 - left : x1 - left] = image[y0:y1, x0:x1]
    interp = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
    return cv2.resize(canvas, (size, size), interpolation=interp)


def _detectors(
    inception: Path | None, i3d: Path | None, num_frames: int, fvd_clip: int
) -> tuple[list[str], dict[str, generative.Detector]]:
    """The loaded FID/FVD detectors, and notes on the metrics that are skipped and why."""
    notes, paths = [], {}
    if inception is None:
        notes.append(
            "FID skipped: no --inception file given (a TorchScript Inception-v3, "
            "see avatardyn_models/metrics/generative.py)."
        )
    elif num_frames < 2:
        notes.append(f"FID skipped: {num_frames} frame; it needs at least 2.")
    else:
        paths["inception"] = inception
    if i3d is None:
        notes.append(
            "FVD skipped: no --i3d file given (a TorchScript I3D, "
            "see avatardyn_models/metrics/generative.py)."
        )
    elif len(generative.video_clips(num_frames, fvd_clip)) < 2:
        notes.append(f"FVD skipped: {num_frames} frames give fewer than 2 clips of {fvd_clip}.")
    else:
        paths["i3d"] = i3d
    return notes, {kind: generative.load_detector(p, kind) for kind, p in paths.items()}


def _swd_scores(ref: np.ndarray, video: np.ndarray) -> dict[str, swd.SWDResult]:
    """SWD and (with enough frames) ST-SWD of [T, H, W, 3] uint8 crops to the reference's."""
    a, b = _to_tensor(list(ref)), _to_tensor(list(video))
    scores = {"swd": swd.swd(a, b)}
    if len(ref) >= ST_SWD_FRAMES:
        scores["st_swd"] = swd.video_swd(a, b, frames=ST_SWD_FRAMES)
    return scores


def _generative(ds, methods, cam_name, frames, crop, detectors, fvd_clip, progress):
    """({method: {"swd"|"st_swd"|"fid"|"fvd": value}}, {method: {"swd"|"st_swd": per-level
    values}}) on the frontal camera's subject crops."""
    ref, crops = _generative_crops(ds, methods, cam_name, frames, crop, progress)
    features = {}
    if "inception" in detectors:
        features["fid"] = lambda video: generative.inception_features(detectors["inception"], video)
    if "i3d" in detectors:
        features["fvd"] = lambda video: generative.i3d_features(detectors["i3d"], video, fvd_clip)
    reference = {k: generative.gaussian_fit(f(ref)) for k, f in features.items()}
    rows, levels = {}, {}
    for m, video in crops.items():
        scores = _swd_scores(ref, video)
        rows[m] = {k: r.mean for k, r in scores.items()} | {
            k: generative.frechet_distance(*reference[k], *generative.gaussian_fit(f(video)))
            for k, f in features.items()
        }
        levels[m] = {k: r.levels for k, r in scores.items()}
    return rows, levels


def _generative_crops(ds, methods, cam_name, frames, crop, progress):
    """[T, crop, crop, 3] uint8 reference and per-method subject-centred crops.

    Two passes (masks for the crop size, then images) so only crops are held in memory.
    """
    dist_cam = ds.cameras[cam_name]
    camera = dist_cam.undistorted()
    boxes = []
    for frame in frames:
        mask = dist_cam.undistort_image(ds.read_mask(cam_name, frame).astype(np.uint8) * 255) >= 128
        ys, xs = np.nonzero(mask)
        boxes.append(
            (ys.min(), ys.max() + 1, xs.min(), xs.max() + 1)
            if len(ys)
            else (0, camera.height, 0, camera.width)
        )
    side = max(max(b[1] - b[0], b[3] - b[2]) for b in boxes)
    side = max(int(math.ceil(side * (1 + 2 * CROP_MARGIN))), 1)
    centres = [((b[0] + b[1]) / 2, (b[2] + b[3]) / 2) for b in boxes]
    ref, crops = [], {m: [] for m in methods}
    for j, (frame, c) in enumerate(zip(frames, centres)):
        ref.append(square_crop(reference_view(ds, dist_cam, frame)[0], c, side, crop))
        for m, folder in methods.items():
            crops[m].append(
                square_crop(
                    read_render(folder / cam_name / f"{frame:06d}.png", camera), c, side, crop
                )
            )
        if progress:
            progress("generative", j + 1, len(frames))
    return np.stack(ref), {m: np.stack(v) for m, v in crops.items()}


def _add_extra(rows: dict[str, dict], extra: dict[str, dict[str, float]] | None) -> list[str]:
    """Merge caller-given columns into the rows; their names in first-seen order."""
    cols: list[str] = []
    for m, values in (extra or {}).items():
        for k, v in values.items():
            if k in METRICS:
                raise DynaError(
                    f"extra column {k!r} of method '{m}' shadows a computed metric",
                    fix=f"rename it (computed: {', '.join(METRICS)})",
                )
            if k not in cols:
                cols.append(k)
            rows[m][k] = None if v is None else float(v)
    for row in rows.values():
        for k in cols:
            row.setdefault(k, None)
    return cols


def read_extra(path: str | Path) -> dict[str, dict[str, float]]:
    """A JSON file {method: {column: number}} of extra table columns."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise DynaError(
            f"cannot read extra columns ({e})",
            path=path,
            fix='write JSON like {"ours": {"dynamics energy": 0.012}}',
        ) from None
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise DynaError(
            "expected {method: {column: number}}",
            path=path,
            fix='write JSON like {"ours": {"dynamics energy": 0.012}}',
        )
    return data
