"""The `deform` stage: static hair once, cloth per chunk (stage units), then one blend.

1. The body (track/body.npz, or the synthetic capture's GT with `body_source="gt"`) is
   posed per frame; `recon/%06d.ply` gives the clouds (frames without one are flagged
   and follow their temporal neighbours).
2. Hair: fitted on the first frame with a cloud, written to `deform/hair.npz` (reused
   while the body and parameters are unchanged).
3. Cloth: chunks of `chunk_frames` frames overlapping by `chunk_overlap`, each a unit
   writing `deform/chunks/<first>-<last>.npz` (resumable, parallel).
4. Blend: linear ramps across the overlaps → `deform/cloth.npz`, and
   `deform/surface_error.png`.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from dynahuman_tools.body import BodyModel, load_body_model
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.deform.blend import blend_chunks, border_rows, chunk_ranges
from dynahuman_tools.deform.config import DeformConfig
from dynahuman_tools.deform.fit import blend_rotations, fit_displacements
from dynahuman_tools.deform.hair import fit_hair, head_mask
from dynahuman_tools.deform.io import (
    CLOTH_FILE,
    BodyMotion,
    ClothResult,
    chunk_name,
    chunk_path,
    read_body_motion,
    read_chunk,
    write_chunk,
    write_cloth,
)
from dynahuman_tools.deform.laplacian import bilaplacian
from dynahuman_tools.deform.plots import plot_surface_error
from dynahuman_tools.errors import DynaError, StageError
from dynahuman_tools.io import read_npz, write_npz
from dynahuman_tools.overlay import write_overlays
from dynahuman_tools.run import StageReport, run_stage, stage_lock
from dynahuman_tools.track.io import read_scan

log = logging.getLogger(__name__)

STAGE = "deform"


@dataclass(frozen=True)
class DeformResult:
    report: StageReport
    cloth: Path | None
    plot: Path | None
    summary: dict
    overlays: list[Path] = field(default_factory=list)


def load_motion_body(motion: BodyMotion, body_model_path: str | Path | None = None) -> BodyModel:
    """The body model `motion` was fitted with (`body_model_path` from the user, else the
    `.npz` recorded with the motion); StageError if its topology differs."""
    body = load_body_model(motion.body_model, body_model_path or None,
                           recorded_path=motion.body_model_path, recorded_in=motion.path)
    if body.topology_id != motion.topology_id:
        raise StageError(f"the body model's topology {body.topology_id} differs from the one the "
                         f"body was fitted with, {motion.topology_id}", path=motion.path,
                         fix="pass the --body-model-path used for tracking")
    return body


def pose_frames(body: BodyModel, motion: BodyMotion, rows: np.ndarray,
                displacement: np.ndarray | None = None):
    """`BodyOutput` of the motion's `rows`, with an optional [V, 3] or [F, V, 3] displacement."""
    with torch.no_grad():
        d = None if displacement is None else torch.as_tensor(displacement, dtype=body.dtype)
        if d is not None and d.dim() == 2:
            d = d[None]
        return body(torch.as_tensor(motion.pose[rows], dtype=body.dtype),
                    torch.as_tensor(motion.shape, dtype=body.dtype)[None],
                    torch.as_tensor(motion.transl[rows], dtype=body.dtype), d)


@dataclass(frozen=True)
class DeformChunk:
    """Stage unit: fit the cloth of one chunk of frames → `deform/chunks/<unit>.npz`."""

    dataset: Dataset
    config: DeformConfig
    motion: BodyMotion
    hair: np.ndarray
    chunks: dict[str, tuple[int, ...]]
    body_model_path: str | None = None

    def __call__(self, unit: str) -> dict:
        frames = list(self.chunks[unit])
        body = load_motion_body(self.motion, self.body_model_path)
        out = pose_frames(body, self.motion, self.motion.rows(frames), self.hair)
        scans = [read_scan(self.dataset, f, self.config.points_per_frame, self.config.seed) for f in frames]
        lap = bilaplacian(body.topology_id, body.faces, body.num_vertices)
        free = ~head_mask(body, self.config)
        fit = fit_displacements(out.vertices, blend_rotations(body.lbs_weights, out.transforms),
                                body.faces, scans, free, lap, self.config)
        supported = fit.supported[:, free].mean(1) if free.any() else np.zeros(len(frames))
        write_chunk(chunk_path(self.dataset, unit), np.asarray(frames), fit.displacement,
                    fit.error_before, fit.error_after, supported, fit.without_points)
        return {"error_before_mm": _median_mm(fit.error_before),
                "error_after_mm": _median_mm(fit.error_after),
                "frames_without_points": [f for f, w in zip(frames, fit.without_points) if w]}


def run_deform(
    dataset: Dataset,
    config: DeformConfig = DeformConfig(),
    *,
    frames: list[int] | None = None,
    body_source: str = "track",
    body_model_path: str | Path | None = None,
    workers: int = 1,
    executor=None,
    overlay: bool = False,
    overlay_cameras: list[str] | None = None,
    overlay_frames: list[int] | None = None,
    progress: bool = True,
    force: bool = False,
    wait: bool = False,
) -> DeformResult:
    """Fit hair and per-frame cloth displacements of `dataset` (module docstring).

    `force`: fit the hair and every chunk again; `wait`: for another process running
    this stage, instead of failing.
    """
    motion = read_body_motion(dataset, body_source)
    body = load_motion_body(motion, body_model_path)
    tracked = {int(f) for f in motion.frames}
    frames = [f for f in dataset.frames if f in tracked] if frames is None else list(frames)
    motion.rows(frames)
    with_cloud = [f for f in frames if (dataset.stage_dir("recon") / f"{f:06d}.ply").is_file()]
    if not with_cloud:
        raise StageError(f"none of the {len(frames)} frames has a point cloud",
                         path=dataset.stage_dir("recon"), fix="run `dyna reconstruct DATASET` first")
    params = {**config.to_dict(), "body_source": body_source, "body_digest": motion.digest(),
              "hair_frame": with_cloud[0]}
    with stage_lock(dataset, STAGE, wait=wait):
        hair = _static_hair(dataset, body, motion, with_cloud[0], config, params, force)
        ranges = chunk_ranges(len(frames), config.chunk_frames, config.chunk_overlap)
        chunks = {chunk_name(frames[a:b]): tuple(frames[a:b]) for a, b in ranges}
        unit_fn = DeformChunk(dataset, config, motion, hair, chunks,
                              None if body_model_path is None else str(body_model_path))
        report = run_stage(dataset, STAGE, list(chunks), unit_fn, params=params, executor=executor,
                           workers=workers, progress=progress, description="deform",
                           output_dirs=[dataset.stage_dir(STAGE) / "chunks"],
                           outputs=functools.partial(unit_outputs, str(dataset.root)), force=force)
        if report.failed:
            return DeformResult(report, None, None, {})
        out = dataset.stage_dir(STAGE)
        result = _blend(dataset, motion, body, frames, ranges, unit_fn)
        write_cloth(out / "cloth.npz", result)
        borders = border_rows(ranges)
        plot_surface_error(out / "surface_error.png", result.frames, result.error_before,
                           result.error_after, result.frames_without_points, borders)
        summary = _summary(result, ranges, body_source)
        overlays = []
        if overlay:
            chosen = frames if overlay_frames is None else [f for f in overlay_frames if f in set(frames)]
            rows = np.array([frames.index(f) for f in chosen], dtype=int)
            displacement = result.cloth[rows] + result.hair[None]
            posed = pose_frames(body, motion, motion.rows(chosen), displacement).vertices.numpy()
            overlays = write_overlays(dataset, chosen, posed, body.faces.numpy(), overlay_cameras)
            summary["overlays"] = len(overlays)
        # run_stage closed the record before the blend; reopen it (keeping the units) to
        # attach the summary, which only exists now.
        dataset.begin_stage(STAGE, params, units=list(chunks), keep_units=True)
        dataset.finish_stage(STAGE, summary)
    return DeformResult(report, out / "cloth.npz", out / "surface_error.png", summary, overlays)


def unit_outputs(root: str, unit: str) -> list[Path]:
    """The file `DeformChunk` writes for chunk `unit`."""
    return [Path(root) / STAGE / "chunks" / f"{unit}.npz"]


def _static_hair(dataset: Dataset, body: BodyModel, motion: BodyMotion, frame: int,
                 config: DeformConfig, params: dict, force: bool) -> np.ndarray:
    """`deform/hair.npz` if it is whole and was fitted with the same `params` (and not
    `force`), else fit and write it."""
    path = dataset.stage_dir(STAGE) / "hair.npz"
    key = hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:16]
    cached = None if force else _cached_hair(path, key, body.num_vertices)
    if cached is not None:
        return cached
    scan = read_scan(dataset, frame, config.points_per_frame, config.seed)
    row = motion.rows([frame])[0]
    hair = fit_hair(body, motion.shape, motion.pose[row], motion.transl[row], scan,
                    bilaplacian(body.topology_id, body.faces, body.num_vertices), config)
    write_npz(path, hair=hair.astype(np.float32), frame=np.int64(frame), key=np.array(key))
    return hair


def _cached_hair(path: Path, key: str, num_vertices: int) -> np.ndarray | None:
    """The hair [V, 3] in `path` if it reads whole and was fitted with `key`, else None: the
    file is a cache, so a missing, stale or damaged one is fitted again, never an error."""
    if not path.is_file():
        return None
    try:
        z = read_npz(path, fix="", keys={"key", "hair"})
    except DynaError as e:
        log.warning("%s; fitting the hair again", e)
        return None
    hair = z.get("hair")
    if str(z.get("key", "")) == key and hair is not None and hair.shape == (num_vertices, 3):
        return hair
    return None


def _blend(dataset, motion, body, frames, ranges, unit_fn: DeformChunk) -> ClothResult:
    """Read the chunk files (whole: `run_stage` checked or wrote them) and blend them."""
    units = list(unit_fn.chunks)
    parts = [read_chunk(chunk_path(dataset, u)) for u in units]
    for part, (a, b), unit in zip(parts, ranges, units):
        if list(part["frames"]) != frames[a:b]:
            raise StageError(f"chunk holds frames {list(part['frames'])[:3]}…, expected {frames[a:b][:3]}…",
                             path=chunk_path(dataset, unit), fix="delete deform/chunks and re-run `dyna deform`")
    n = len(frames)

    def blended(key):
        return blend_chunks([p[key].astype(np.float32) for p in parts], ranges, n)

    without = np.zeros(n, bool)
    for part, (a, b) in zip(parts, ranges):
        without[a:b] |= part["frames_without_points"].astype(bool)
    return ClothResult(np.asarray(frames, np.int64), blended("cloth"), unit_fn.hair, body.topology_id,
                       motion.body_model, motion.body_model_path, motion.source,
                       _relative(dataset, motion.path), blended("error_before"),
                       blended("error_after"), blended("supported"), without)


def _relative(dataset: Dataset, path: Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(dataset.root.resolve()))
    except ValueError:
        return str(path)


def _median_mm(values: np.ndarray) -> float | None:
    finite = values[np.isfinite(values)]
    return round(float(np.median(finite)) * 1000, 3) if finite.size else None


def _summary(result: ClothResult, ranges, body_source: str) -> dict:
    magnitude = np.linalg.norm(result.cloth, axis=-1)
    return {
        "body_source": body_source,
        "frames": len(result.frames),
        "chunks": len(ranges),
        "error_before_mm": _median_mm(result.error_before),
        "error_after_mm": _median_mm(result.error_after),
        "supported_fraction": round(float(np.nanmean(result.supported)), 3),
        "cloth_max_mm": round(float(magnitude.max()) * 1000, 2) if magnitude.size else 0.0,
        "hair_max_mm": round(float(np.linalg.norm(result.hair, axis=-1).max()) * 1000, 2),
        "frames_without_points": [int(f) for f in result.frames[result.frames_without_points]],
        "files": {"cloth": CLOTH_FILE, "plot": "deform/surface_error.png"},
    }
