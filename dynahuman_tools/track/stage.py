"""`dyna track`: the three-step body fit on the stage runner, resumable unit by unit.

Units of the stage "track" (all in one record; each step is one `run_stage` call, so a
step starts only when the previous one is complete):

    step1                     the whole sequence            → track/step1.npz
    step2-<first>-<last>      a batch of frames             → track/step2/<first>-<last>.npz
    step3-<first>-<last>      a chunk (120 frames, 20 overlap) → track/step3/<first>-<last>.npz
                              (held to step 2's fit by `guard.py`: guard_retries, guard_fallback)

then the chunks are blended (and held to step 2's fit again where they overlap), frames
whose residual stands out are flagged, and `track/body.npz` and `track/residuals.png` are
written. Smoothing is in physical units from the dataset's fps (in the stage params).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from dynahuman_tools.body import BodyModel, load_body_model
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import StageError
from dynahuman_tools.run import StageReport, run_stage, stage_lock
from dynahuman_tools.track import evaluate, io, plots
from dynahuman_tools.track.config import TrackConfig
from dynahuman_tools.track.fit import Motion
from dynahuman_tools.track.guard import Residuals, fall_back
from dynahuman_tools.track.kinematics import FitBody, voxel_subsample
from dynahuman_tools.track.priors import free_joints
from dynahuman_tools.track.step1 import fit_step1, key_frame_rows
from dynahuman_tools.track.step2 import fit_step2
from dynahuman_tools.track.step3 import blend_chunks, chunk_ranges, fit_step3

STAGE = "track"
STEPS = ("step1", "step2", "step3")
_RERUN = "re-run `dyna track DATASET` (finished units are kept)"


@dataclass
class TrackReport:
    """What `track` did: one `StageReport` per step, the result file and its summary."""

    steps: dict[str, StageReport] = field(default_factory=dict)
    result: Path | None = None
    summary: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.result is not None and all(r.ok for r in self.steps.values())


def plan_units(frames: list[int], config: TrackConfig) -> dict[str, tuple[str, int, int]]:
    """Unit name → (step, first row, stop row) over the tracked `frames`."""
    units = {"step1": ("step1", 0, len(frames))}
    for start in range(0, len(frames), config.step2_batch):
        stop = min(start + config.step2_batch, len(frames))
        units[f"step2-{frames[start]:06d}-{frames[stop - 1]:06d}"] = ("step2", start, stop)
    for start, stop in chunk_ranges(len(frames), config.chunk_frames, config.chunk_overlap):
        units[f"step3-{frames[start]:06d}-{frames[stop - 1]:06d}"] = ("step3", start, stop)
    return units


def body_config(body: BodyModel) -> tuple[str, str]:
    """(config id, model file) of a body model: "anny", or "smplx:<sha256[:16]>" of its file."""
    model_file = getattr(body, "model_file", None)
    if model_file is None:
        return body.name, ""
    digest = hashlib.sha256(Path(model_file).read_bytes()).hexdigest()[:16]
    return f"{body.name}:{digest}", str(model_file)


def track(
    dataset: Dataset,
    config: TrackConfig = TrackConfig(),
    *,
    body: str = "anny",
    body_model_path: str | Path | None = None,
    frames: list[int] | None = None,
    workers: int = 1,
    executor=None,
    progress: bool = True,
    force: bool = False,
    wait: bool = False,
) -> TrackReport:
    """Track the body over `frames` (default: all) and write `track/body.npz`.

    Stops after a step with failed units (the report lists them); a re-run resumes,
    redoing units whose files are gone. `force`: fit every step again; `wait`: for
    another process running this stage, instead of failing.
    """
    model = load_body_model(body, body_model_path)
    frames = sorted(dataset.frames if frames is None else frames)
    if len(frames) < 1:
        raise StageError("no frames to track", path=dataset.root, fix="pass --frames with frames of the dataset")
    if config.layout not in model.marker_layouts():
        raise StageError(f"body model {body!r} has no marker layout {config.layout!r} "
                         f"(it has {list(model.marker_layouts())})", fix="choose another --body")
    markers_path = dataset.root / io.MARKERS_FILE
    io.read_markers(markers_path, frames, model.marker_layouts()[config.layout], config)  # fail early
    config_id, model_file = body_config(model)
    params = {"config": config.to_dict(), "body": body, "body_config": config_id,
              "body_model_path": model_file or None, "frames": frames, "fps": dataset.fps}
    units = plan_units(frames, config)
    fn = functools.partial(run_unit, str(dataset.root), params)
    outputs = functools.partial(unit_outputs, str(dataset.root))
    report = TrackReport()
    with stage_lock(dataset, STAGE, wait=wait):
        for step in STEPS:
            names = [u for u, (s, _, _) in units.items() if s == step]
            # A step with one unit runs in this process: a worker would first spend seconds
            # importing torch and building the body model. `force` clears the whole record
            # with the first step.
            report.steps[step] = run_stage(
                dataset, STAGE, names, fn, params=params, executor=executor,
                workers=min(workers, len(names)), description=f"track {step}", progress=progress,
                outputs=outputs, stage_units=list(units), force=force and step == STEPS[0])
            if not report.steps[step].ok:
                return report
        with single_threaded():
            report.result, report.summary = finalize(dataset, params, units)
        dataset.begin_stage(STAGE, params, units=list(units))
        dataset.finish_stage(STAGE, report.summary)
    return report


@dataclass
class _Context:
    dataset: Dataset
    config: TrackConfig
    body: BodyModel
    fit_body: FitBody
    free: torch.Tensor
    frames: list[int]
    names: list[str]
    fps: float


@functools.lru_cache(maxsize=4)
def _fit_body(body_name: str, model_path: str | None, layout: str, spacing: float) -> FitBody:
    body = load_body_model(body_name, model_path)
    with torch.no_grad():
        rest = body.rest_vertices(body.default_shape()[None])[0].numpy()
    return FitBody(body, layout, torch.from_numpy(voxel_subsample(rest, spacing)))


def _context(root: str, params: dict) -> _Context:
    config = TrackConfig.from_dict(params["config"])
    fit_body = _fit_body(params["body"], params["body_model_path"], config.layout, config.surface_spacing)
    body = fit_body.body
    return _Context(Dataset.open(root), config, body, fit_body, free_joints(body, config.layout),
                    list(params["frames"]), body.marker_layouts()[config.layout], float(params["fps"]))


@contextlib.contextmanager
def single_threaded():
    """Run torch on one thread inside the block.

    The fit's tensors are small (a few MB): with intra-op threads torch spends its time
    synchronising them, ~10× slower on a busy 2-core machine. Use `workers` (processes,
    one unit each) for parallelism instead.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def run_unit(root: str, params: dict, unit: str) -> dict:
    """Compute one unit of the track stage (see the module docstring) and write its file."""
    with single_threaded():
        return _compute_unit(root, params, unit)


def _compute_unit(root: str, params: dict, unit: str) -> dict:
    ctx = _context(root, params)
    step, start, stop = plan_units(ctx.frames, ctx.config)[unit]
    track_all = io.read_markers(ctx.dataset.root / io.MARKERS_FILE, ctx.frames, ctx.names, ctx.config)
    if step == "step1":
        return _run_step1(ctx, track_all)
    rows = np.arange(start, stop)
    track = track_all.take(rows)
    scans = [io.read_scan(ctx.dataset, ctx.frames[r], ctx.config.points_per_frame, ctx.config.seed) for r in rows]
    step1 = io.read_motion(_step1_path(ctx.dataset), fix=_RERUN)
    shape = torch.from_numpy(step1["shape"])
    path = _unit_path(ctx.dataset, unit)
    if step == "step3":
        return _run_step3(ctx, params, rows, track, scans, shape, path)
    motion = Motion.from_pose(step1["pose"][rows], step1["transl"][rows])
    fitted = fit_step2(ctx.fit_body, ctx.free, ctx.config, motion, shape, track, scans)
    pose = fitted.pose()
    marker_res, point_res = evaluate.residuals(ctx.body, ctx.config.layout, shape.numpy(), pose,
                                               fitted.transl, track, scans)
    io.write_motion(path, np.asarray(track.frames), pose, fitted.transl,
                    residual_markers=marker_res, residual_points=point_res)
    return {"marker_mm": _median_mm(marker_res), "points_mm": _median_mm(point_res)}


def _run_step3(ctx: _Context, params: dict, rows: np.ndarray, track: io.MarkerTrack,
               scans: list[io.Scan | None], shape: torch.Tensor, path: Path) -> dict:
    """One step-3 chunk, held to step 2's residuals; the file records what the guard did."""
    step2 = _step_arrays(ctx, params, "step2")
    motion = Motion.from_pose(step2["pose"][rows], step2["transl"][rows])
    reference = _step2_residuals(step2).take(rows)
    guarded = fit_step3(ctx.fit_body, ctx.free, ctx.config, motion, shape, track, scans, ctx.fps, reference)
    io.write_motion(path, np.asarray(track.frames), guarded.motion.pose(), guarded.motion.transl,
                    residual_markers=guarded.residuals.markers, residual_points=guarded.residuals.points,
                    guard_retries=guarded.retries, guard_fallback=guarded.fallback)
    return {"marker_mm": _median_mm(guarded.residuals.markers), "points_mm": _median_mm(guarded.residuals.points),
            "frames_resolved": int((guarded.retries > 0).sum()), "frames_fallback": int(guarded.fallback.sum())}


def _run_step1(ctx: _Context, track: io.MarkerTrack) -> dict:
    has_scan = np.array([(ctx.dataset.stage_dir("recon") / f"{f:06d}.ply").is_file() for f in ctx.frames])
    key_scans = {}
    for row in key_frame_rows(has_scan, ctx.config.shape_points_frames):
        scan = io.read_scan(ctx.dataset, ctx.frames[row], ctx.config.points_per_frame, ctx.config.seed)
        if scan is not None:
            key_scans[int(row)] = scan
    result = fit_step1(ctx.fit_body, ctx.free, ctx.config, track, ctx.names, key_scans)
    pose = result.motion.pose()
    shape = result.shape.numpy()
    marker_res, _ = evaluate.residuals(ctx.body, ctx.config.layout, shape, pose, result.motion.transl, track)
    io.write_motion(_step1_path(ctx.dataset), track.frames, pose, result.motion.transl,
                    shape=shape, residual_markers=marker_res)
    return {"marker_mm": _median_mm(marker_res), "shape": [round(float(s), 4) for s in shape]}


def finalize(dataset: Dataset, params: dict, units: dict) -> tuple[Path, dict]:
    """Blend the step-3 chunks, hold the blend to step 2's fit, flag outlier frames, write
    body.npz and the plot."""
    ctx = _context(str(dataset.root), params)
    track = io.read_markers(dataset.root / io.MARKERS_FILE, ctx.frames, ctx.names, ctx.config)
    step1 = io.read_motion(_step1_path(dataset), fix=_RERUN)
    step2 = _step_arrays(ctx, params, "step2")
    chunks = [(name, start, stop) for name, (step, start, stop) in units.items() if step == "step3"]
    guard_retries = np.zeros(len(ctx.frames), np.int64)
    fallback = np.zeros(len(ctx.frames), bool)
    motions = []
    for name, start, stop in chunks:
        arrays = io.read_motion(_unit_path(dataset, name), fix=_RERUN)
        motions.append(Motion.from_pose(arrays["pose"], arrays["transl"]))
        guard_retries[start:stop] = np.maximum(guard_retries[start:stop], arrays["guard_retries"].astype(np.int64))
        fallback[start:stop] |= arrays["guard_fallback"] > 0
    blended = blend_chunks(motions, [(a, b) for _, a, b in chunks], len(ctx.frames))
    scans = [io.read_scan(dataset, f, ctx.config.points_per_frame, ctx.config.seed) for f in ctx.frames]
    evaluate_rows = functools.partial(_evaluate_rows, ctx.body, ctx.config.layout, step1["shape"], track, scans)
    # Two chunks that each keep the guard can still breach it where they are blended.
    final, final_residuals, pinned = fall_back(
        blended, evaluate_rows(blended, np.arange(len(ctx.frames))),
        Motion.from_pose(step2["pose"], step2["transl"]), _step2_residuals(step2), evaluate_rows, ctx.config)
    fallback |= pinned
    residuals = {
        "residual_markers_step1": step1["residual_markers"],
        "residual_markers_step2": step2["residual_markers"],
        "residual_markers_step3": final_residuals.markers,
        "residual_points_step2": step2["residual_points"],
        "residual_points_step3": final_residuals.points,
    }
    flags = {
        "markers_interpolated": track.interpolated,
        "frames_markers_interpolated": track.frames_interpolated,
        "frames_without_points": np.array([s is None for s in scans]),
        "frames_step3_resolved": (guard_retries > 0) & ~fallback,
        "frames_step3_fallback": fallback,
        "frames_flagged": evaluate.flagged_frames(final_residuals.markers, final_residuals.points, ctx.config),
    }
    config_id, model_file = body_config(ctx.body)
    result = io.TrackResult(
        body_model=ctx.body.name, body_config=config_id, topology_id=ctx.body.topology_id,
        layout=ctx.config.layout, shape=step1["shape"], frames=np.asarray(ctx.frames), pose=final.pose(),
        transl=final.transl, residuals=residuals, flags=flags, body_model_path=model_file,
    )
    path = dataset.root / io.BODY_FILE
    io.write_track_result(path, result)
    plots.plot_residuals(dataset.stage_dir(STAGE) / "residuals.png", result)
    frames = np.asarray(ctx.frames)
    summary = {
        "result": io.BODY_FILE, "plot": f"{STAGE}/residuals.png", "frames": len(ctx.frames),
        "chunks": len(chunks),
        "frames_markers_interpolated": int(flags["frames_markers_interpolated"].sum()),
        "frames_without_points": int(flags["frames_without_points"].sum()),
        **{f"median_{k[len('residual_'):]}_mm": _median_mm(v) for k, v in residuals.items()},
        # Frame numbers, not counts: what `dyna info` and `--overlay-frames flagged` show.
        "step3_resolved": [int(f) for f in frames[flags["frames_step3_resolved"]]],
        "step3_fallback": [int(f) for f in frames[flags["frames_step3_fallback"]]],
        "flagged": [int(f) for f in frames[flags["frames_flagged"]]],
    }
    return path, summary


def _evaluate_rows(body: BodyModel, layout: str, shape: np.ndarray, track: io.MarkerTrack,
                   scans: list[io.Scan | None], motion: Motion, rows: np.ndarray) -> Residuals:
    """The residuals of `motion` (all frames) at `rows` (what `guard.fall_back` evaluates)."""
    part = motion.take(rows)
    return Residuals.of(*evaluate.residuals(body, layout, shape, part.pose(), part.transl, track.take(rows),
                                            [scans[r] for r in rows]))


def _step2_residuals(arrays: dict[str, np.ndarray]) -> Residuals:
    return Residuals.of(arrays["residual_markers"], arrays.get("residual_points"))


def _step_arrays(ctx: _Context, params: dict, step: str) -> dict[str, np.ndarray]:
    """The per-frame arrays of all units of `step`, concatenated in frame order."""
    parts = [io.read_motion(_unit_path(ctx.dataset, name), fix=_RERUN)
             for name, (s, _, _) in plan_units(ctx.frames, ctx.config).items() if s == step]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _step1_path(dataset: Dataset) -> Path:
    return dataset.stage_dir(STAGE) / "step1.npz"


def _unit_path(dataset: Dataset, unit: str) -> Path:
    return unit_outputs(str(dataset.root), unit)[0]


def unit_outputs(root: str, unit: str) -> list[Path]:
    """The file unit `unit` writes: `track/step1.npz` or `track/<step>/<first>-<last>.npz`."""
    step, _, rest = unit.partition("-")
    folder = Path(root) / STAGE
    return [folder / "step1.npz"] if step == "step1" else [folder / step / f"{rest}.npz"]


def _median_mm(values: np.ndarray | None) -> float | None:
    if values is None or not np.isfinite(values).any():
        return None
    return round(float(np.nanmedian(values)) * 1000.0, 3)
