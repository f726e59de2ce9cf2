"""The `markers` stage: 2D keypoints per frame and view, then robust 3D markers.

Detection runs per frame as stage units (`markers/kp2d/%06d.npz`, resumable, parallel);
triangulation then solves every (frame, keypoint) at once and writes
`markers/keypoints2d.npz` and `markers/markers3d.npz` (DESIGN.md). The stage record's
summary holds per-camera reprojection statistics, warnings about cameras whose residuals
point to bad calibration, and the frames without markers with the reason.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import StageError
from dynahuman_tools.io import read_npz, write_npz
from dynahuman_tools.markers.detect import Detector, make_detector
from dynahuman_tools.markers.layouts import COCO17_FEET
from dynahuman_tools.markers.overlay import draw_overlay
from dynahuman_tools.markers.triangulate import Triangulation, triangulate_cameras
from dynahuman_tools.overlay import write_overlay_image
from dynahuman_tools.run import StageReport, run_stage, stage_lock

log = logging.getLogger(__name__)

STAGE = "markers"
LAYOUT = COCO17_FEET
# A deleted frame file is detected again; a damaged one that kept its size would pass the
# stage's check of finished units and be kept.
_KP2D_REDO = "delete this file and re-run `dyna markers DATASET` (the frame is detected again)"
#: A camera is flagged when its median residual exceeds this multiple of the others' median
#: (and `BAD_CAMERA_MIN_PX`, so noise-free residuals near 0 never trigger it).
BAD_CAMERA_RATIO = 3.0
BAD_CAMERA_MIN_PX = 2.0


@dataclass(frozen=True)
class MarkersConfig:
    """Options of `dyna markers`.

    Attributes:
        detector: one of `detect.DETECTORS`.
        keypoints_dir: JSON folder for the openpose-json / easymocap-json detectors
            (default for easymocap-json: the ingested capture's `annots/`).
        gt_path: GT markers for `--detector gt` (default: the capture's `gt/markers3d.npz`).
        model_complexity: BlazePose model 0 (lite), 1 (full) or 2 (heavy).
        min_views: views that must agree on a marker.
        reproj_thresh: RANSAC inlier threshold in pixels.
    """

    detector: str = "mediapipe"
    keypoints_dir: str | None = None
    gt_path: str | None = None
    model_complexity: int = 1
    min_views: int = 2
    reproj_thresh: float = 10.0

    def detection_params(self) -> dict:
        """What the per-frame units depend on; changing the rest keeps the detections."""
        return {k: v for k, v in asdict(self).items() if k not in ("min_views", "reproj_thresh")}


@dataclass(frozen=True)
class MarkersResult:
    report: StageReport
    summary: dict
    keypoints2d: Path
    markers3d: Path
    overlays: list[Path]


@dataclass(frozen=True)
class DetectFrame:
    """Stage unit: detect keypoints in every view of one frame → `kp2d/%06d.npz`."""

    dataset: Dataset
    detector: Detector

    def __call__(self, unit: str) -> dict:
        frame = int(unit)
        names = self.dataset.camera_names
        kp = np.zeros((len(names), LAYOUT.size, 3), dtype=np.float32)
        for v, cam in enumerate(names):
            found = self.detector.detect(self.dataset, cam, frame)
            if found is not None:
                kp[v] = found
        seen = (kp[..., 2] > 0).any(-1)
        write_npz(_kp2d_path(self.dataset, frame), frame=np.int32(frame), cams=np.array(names),
                  kp=kp, layout=np.array(LAYOUT.name))
        return {"views": int(seen.sum())}


def run_markers(
    dataset: Dataset,
    config: MarkersConfig = MarkersConfig(),
    *,
    frames: list[int] | None = None,
    workers: int = 1,
    executor=None,
    overlay: bool = False,
    overlay_cameras: list[str] | None = None,
    overlay_frames: list[int] | None = None,
    progress: bool = True,
    force: bool = False,
    wait: bool = False,
) -> MarkersResult:
    """Detect, triangulate and write the markers of `dataset` (see the module docstring).

    `force`: detect again in frames already done; `wait`: for another process running
    this stage, instead of failing.
    """
    if config.min_views < 2:
        raise StageError(f"--min-views {config.min_views} is below 2", fix="use --min-views 2 or more")
    if config.min_views > len(dataset.camera_names):
        raise StageError(
            f"--min-views {config.min_views} exceeds the {len(dataset.camera_names)} cameras",
            path=dataset.root, fix=f"use --min-views {len(dataset.camera_names)} or less",
        )
    frames = list(dataset.frames if frames is None else frames)
    detector = _detector(dataset, config)
    units = [f"{f:06d}" for f in frames]
    params = config.detection_params()
    with stage_lock(dataset, STAGE, wait=wait):
        report = run_stage(dataset, STAGE, units, DetectFrame(dataset, detector), params=params,
                           executor=executor, workers=workers, progress=progress,
                           description=f"markers ({config.detector})",
                           outputs=functools.partial(unit_outputs, str(dataset.root)), force=force)
        kp = _gather_keypoints(dataset, frames, report.failed)
        cameras = [dataset.cameras[c] for c in dataset.camera_names]
        tri, views_seen = triangulate_frames(kp, cameras, config)
        markers = np.concatenate([tri.points, tri.confidence[:, None]], 1)
        markers = markers.reshape(len(frames), LAYOUT.size, 4).astype(np.float32)
        out = dataset.stage_dir(STAGE)
        frames_a = np.asarray(frames, dtype=np.int32)
        write_npz(out / "keypoints2d.npz", frames=frames_a, cams=np.array(dataset.camera_names),
                  kp=kp.astype(np.float32), layout=np.array(LAYOUT.name))
        write_npz(out / "markers3d.npz", frames=frames_a, markers=markers, names=np.array(LAYOUT.names),
                  layout=np.array(LAYOUT.name))
        summary = _summary(dataset, config, frames, tri, views_seen, report.failed)
        for warning in summary["warnings"]:
            log.warning(warning)
        overlays = []
        if overlay:
            overlays = write_overlays(dataset, frames, kp, markers, overlay_cameras, overlay_frames)
            summary["overlays"] = len(overlays)
        if not report.failed:
            # run_stage closed the record before triangulation; reopen it (keeping the units)
            # to attach the summary, which only exists now.
            dataset.begin_stage(STAGE, params, units=units, keep_units=True)
            dataset.finish_stage(STAGE, summary)
    return MarkersResult(report, summary, out / "keypoints2d.npz", out / "markers3d.npz", overlays)


def triangulate_frames(
    kp: np.ndarray, cameras: list, config: MarkersConfig
) -> tuple[Triangulation, np.ndarray]:
    """[F, C, K, 3] keypoints → triangulation of the F·K points, and [F] views seeing the person.

    A frame seen by fewer than `min_views` views gets no markers at all, even where two
    views happen to agree, so tracking never fits to a frame the cameras barely saw.
    """
    f, c, k = kp.shape[:3]
    views_seen = (kp[..., 2] > 0).any(-1).sum(1)
    tri = triangulate_cameras(kp.transpose(0, 2, 1, 3).reshape(f * k, c, 3), cameras,
                              reproj_thresh=config.reproj_thresh, min_views=config.min_views)
    too_few = np.repeat(views_seen < config.min_views, k)
    tri.confidence[too_few] = 0.0
    tri.points[too_few] = 0.0
    tri.inliers[too_few] = False
    tri.residuals[too_few] = np.nan
    return tri, views_seen


def camera_statistics(tri: Triangulation, names: list[str]) -> dict[str, dict]:
    """Per camera: median/p90 residual (px) of its observations of accepted markers, inlier ratio."""
    stats = {}
    for v, name in enumerate(names):
        res = tri.residuals[:, v]
        res = res[np.isfinite(res)]
        stats[name] = {
            "observations": int(res.size),
            "inlier_ratio": float(tri.inliers[:, v].sum() / res.size) if res.size else None,
            "median_px": float(np.median(res)) if res.size else None,
            "p90_px": float(np.percentile(res, 90)) if res.size else None,
        }
    return stats


def bad_camera_warnings(stats: dict[str, dict]) -> list[str]:
    """Cameras whose median residual is > `BAD_CAMERA_RATIO` × the other cameras' median."""
    medians = {n: s["median_px"] for n, s in stats.items() if s["median_px"] is not None}
    warnings = []
    for name, med in medians.items():
        others = [m for n, m in medians.items() if n != name]
        if not others:
            continue
        ref = float(np.median(others))
        if med > max(BAD_CAMERA_RATIO * ref, BAD_CAMERA_MIN_PX):
            warnings.append(
                f"camera '{name}': median reprojection residual {med:.1f} px is "
                f"{med / max(ref, 1e-9):.1f}× the other cameras' {ref:.1f} px — check its "
                "calibration (cameras.json) and whether its images/masks are offset or from "
                "another camera"
            )
    return warnings


def write_overlays(dataset: Dataset, frames: list[int], kp: np.ndarray, markers: np.ndarray,
                   cameras: list[str] | None = None, only_frames: list[int] | None = None) -> list[Path]:
    """JPEGs `markers/overlay/<cam>/%06d.jpg` with detections, markers and bones."""
    names = dataset.camera_names
    chosen = names if cameras is None else cameras
    unknown = sorted(set(chosen) - set(names))
    if unknown:
        raise StageError(f"--overlay-cameras {unknown} are not in the dataset ({', '.join(names)})",
                         path=dataset.root, fix="pick cameras listed by `dyna info`")
    wanted = set(frames if only_frames is None else only_frames)
    out = []
    for i, frame in enumerate(frames):
        if frame not in wanted:
            continue
        for cam in chosen:
            v = names.index(cam)
            image = draw_overlay(dataset.read_image(cam, frame), dataset.cameras[cam], kp[i, v],
                                 markers[i], LAYOUT)
            out.append(write_overlay_image(dataset, STAGE, cam, frame, image))
    return out


def _detector(dataset: Dataset, config: MarkersConfig) -> Detector:
    source = dataset.source
    source_dir = Path(source["path"]) if source.get("path") else None
    keypoints_dir, gt_path = config.keypoints_dir, config.gt_path
    if config.detector in ("openpose-json", "easymocap-json"):
        if source.get("resize") or source.get("undistort"):
            raise StageError(
                f"the dataset was ingested with resize={source.get('resize')!r}, "
                f"undistort={source.get('undistort')!r}: keypoint files in the source's pixels "
                "no longer match its images", path=dataset.root,
                fix="ingest without --resize/--undistort, or use --detector mediapipe",
            )
        if keypoints_dir is None and config.detector == "easymocap-json" and source_dir is not None:
            keypoints_dir = source_dir / "annots"
    if config.detector == "gt" and gt_path is None and source_dir is not None:
        gt_path = source_dir / "gt" / "markers3d.npz"
    return make_detector(config.detector, keypoints_dir=keypoints_dir, gt_path=gt_path,
                         model_complexity=config.model_complexity)


def _kp2d_path(dataset: Dataset, frame: int) -> Path:
    return dataset.stage_dir(STAGE) / "kp2d" / f"{frame:06d}.npz"


def unit_outputs(root: str, unit: str) -> list[Path]:
    """The file `DetectFrame` writes for frame `unit`."""
    return [Path(root) / STAGE / "kp2d" / f"{unit}.npz"]


def _gather_keypoints(dataset: Dataset, frames: list[int], failed: dict[str, str]) -> np.ndarray:
    """[F, C, K, 3] from the per-frame files (whole: `run_stage` checked or wrote them);
    frames whose unit failed stay zero."""
    names = dataset.camera_names
    kp = np.zeros((len(frames), len(names), LAYOUT.size, 3), dtype=np.float32)
    for i, frame in enumerate(frames):
        if f"{frame:06d}" in failed:
            continue
        path = _kp2d_path(dataset, frame)
        z = read_npz(path, fix=_KP2D_REDO, error=StageError)
        if [str(c) for c in z.get("cams", [])] != names or str(z.get("layout")) != LAYOUT.name:
            raise StageError(
                f"written for cameras {list(z.get('cams', []))} / layout {z.get('layout')}, the "
                f"dataset has {names} / {LAYOUT.name}", path=path,
                fix=f"delete {path.parent} and run `dyna markers` again",
            )
        kp[i] = z["kp"]
    return kp


def _summary(dataset, config, frames, tri, views_seen, failed) -> dict:
    names = dataset.camera_names
    stats = camera_statistics(tri, names)
    k = LAYOUT.size
    per_frame_conf = tri.confidence.reshape(len(frames), k)
    missing = {}
    for i, frame in enumerate(frames):
        unit = f"{frame:06d}"
        if unit in failed:
            missing[unit] = f"detection failed: {failed[unit]}"
        elif views_seen[i] < config.min_views:
            missing[unit] = (f"person seen in {int(views_seen[i])} of {len(names)} views "
                             f"(--min-views {config.min_views})")
        elif not (per_frame_conf[i] > 0).any():
            missing[unit] = "no keypoint agreed across views"
    return {
        "detector": config.detector,
        "layout": LAYOUT.name,
        "min_views": config.min_views,
        "reproj_thresh_px": config.reproj_thresh,
        "frames": len(frames),
        "markers_accepted": float((tri.confidence > 0).mean()) if tri.confidence.size else 0.0,
        "cameras": stats,
        "warnings": bad_camera_warnings(stats),
        "frames_without_markers": missing,
    }
