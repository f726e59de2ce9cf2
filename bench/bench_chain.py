"""The whole capture-processing chain on the demo capture, measured against its ground truth.

Synthesizes the demo's training subject (`dyna synth --preset demo`, walk → turn → reach) once,
then runs `dyna run` on it — ingest → reconstruct → markers (built-in detector) → track →
deform → embed-textures — `--repeats` times, each into a fresh dataset, and reports the
wall time per stage (median, min, max) and the error the last run leaves against the
synthetic capture's exact ground truth (quality figures: one value each):

- markers: 3D marker error (median / p90, accepted markers);
- track: MPJPE over all joints (the same body model as the GT) and per-vertex error;
- deform: posed clothed surface error vs the GT clothed mesh (point-to-plane, median/p90);
- textures: PSNR of the embedded textures vs the GT textures over observed texels;
- texture stability (`texture_stability`): texel drift between consecutive frames
  (`texture.stability.texture_drift`, median / p90 texels per frame) of the embedded
  video, of its raw frames when it was aligned (`textures/raw/`), and of the GT textures;
  the fold-band energy over time of a *static* garment region as a ratio to the GT's (fake
  dynamics: 1 is the GT); the fold-band correlation with the GT on the folding texels
  (do the folds' shading changes come through?).

`--measure DATASET` skips the runs and measures a finished dataset against its capture's
GT (`--gt`, default the ingest source's gt/), e.g. before/after re-embedding a copy:

    python bench/bench_chain.py [--out DIR] [--detector mediapipe] [--repeats 3] [--preset demo]
    python bench/bench_chain.py --measure /tmp/demo_out/dataset [--gt /tmp/demo_out/capture/gt]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
import torch
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _data import synth_capture  # noqa: E402
from _timing import stats  # noqa: E402

from avatardyn_models.demo import TRAIN_MOTIONS  # noqa: E402
from avatardyn_models.metrics.wrinkles import DEFAULT_FOLD_BAND, band_sigmas, masked_blur  # noqa: E402
from dynahuman_tools.body import load_body_model  # noqa: E402
from dynahuman_tools.body.texel_map import TexelMap  # noqa: E402
from dynahuman_tools.dataset import Dataset  # noqa: E402
from dynahuman_tools.deform import deformed_vertices  # noqa: E402
from dynahuman_tools.io import write_json  # noqa: E402
from dynahuman_tools.run.pipeline import PipelineOptions, run_pipeline  # noqa: E402
from dynahuman_tools.synth import preset  # noqa: E402
from dynahuman_tools.texture.align import chart_labels  # noqa: E402
from dynahuman_tools.texture.exr import read_exr  # noqa: E402
from dynahuman_tools.texture.finalize import RAW, read_colors  # noqa: E402
from dynahuman_tools.texture.stability import texture_drift  # noqa: E402
from dynahuman_tools.texture.video import read_texture_index, read_valid_mask  # noqa: E402
from dynahuman_tools.track.io import read_track_result  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
STATIC_QUANTILE = 25  # garment texels whose GT fold height varies least over time (percent)
REGION_ERODE = 7  # texels: the static region keeps this far from the garment's border


def _stats(values_mm: np.ndarray) -> dict:
    return {"median": float(np.median(values_mm)), "p90": float(np.percentile(values_mm, 90))}


def _posed(body, shape, pose, transl):
    with torch.no_grad():
        out = body(torch.as_tensor(pose, dtype=torch.float32), torch.as_tensor(shape, dtype=torch.float32)[None],
                   torch.as_tensor(transl, dtype=torch.float32))
    return out.joints.numpy(), out.vertices.numpy()


def marker_error(ds: Dataset, gt: Path) -> dict:
    with np.load(ds.root / "markers" / "markers3d.npz", allow_pickle=False) as m, \
            np.load(gt / "markers3d.npz", allow_pickle=False) as g:
        layout = str(m["layout"])
        rows = np.searchsorted(g["frames"], m["frames"])
        est, ref = m["markers"], g[layout][rows]
    ok = est[..., 3] > 0
    return {**_stats(np.linalg.norm(est[..., :3] - ref, axis=-1)[ok] * 1000), "accepted": float(ok.mean())}


def track_error(ds: Dataset, gt: Path, body) -> dict:
    fit = read_track_result(ds.root / "track" / "body.npz")
    with np.load(gt / "body.npz", allow_pickle=False) as g:
        rows = np.searchsorted(g["frames"], fit.frames)
        gt_joints, gt_verts = _posed(body, g["shape"], g["pose"][rows], g["transl"][rows])
    joints, verts = _posed(body, fit.shape, fit.pose, fit.transl)
    return {
        "mpjpe_mm": float(np.linalg.norm(joints - gt_joints, axis=-1).mean() * 1000),
        "vertex_error_mm": _stats(np.linalg.norm(verts - gt_verts, axis=-1).ravel() * 1000),
    }


def surface_error(ds: Dataset, gt: Path) -> dict:
    import trimesh

    _, frames, verts = deformed_vertices(ds)
    errors = []
    for frame, v in zip(frames, verts):
        mesh = trimesh.load(gt / "meshes" / f"{frame:06d}.ply", process=False)
        _, idx = cKDTree(mesh.vertices).query(v)
        d = np.einsum("nd,nd->n", v - mesh.vertices[idx], mesh.vertex_normals[idx])
        errors.append(np.abs(d))
    return _stats(np.concatenate(errors) * 1000)


def texture_psnr(ds: Dataset, gt: Path) -> dict:
    values = []
    for frame in ds.frames:
        est = read_exr(ds.root / "textures" / f"{frame:06d}.exr")
        ref = read_exr(gt / "textures" / f"{frame:06d}.exr", layers=["color"])["color"]
        if ref.shape != est["color"].shape:
            continue
        seen = est["weight"][..., 0] > 0 if "weight" in est else np.any(ref > 0, axis=-1)
        err = (est["color"] - ref)[seen]
        values.append(10 * np.log10(1.0 / max(float(np.mean(err**2)), 1e-12)))
    return {"psnr_observed_db": float(np.median(values)) if values else None, "frames": len(values)}


def gt_texture_video(gt: Path, frames: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """GT colour [T, R, R, 3] and fold height [T, R, R] of `frames` (`gt/textures/`)."""
    layers = [read_exr(gt / "textures" / f"{f:06d}.exr", ["color", "height"]) for f in frames]
    return (np.stack([x["color"] for x in layers]), np.stack([x["height"][..., 0] for x in layers]))


def fold_band(colors: np.ndarray, region: np.ndarray) -> torch.Tensor:
    """[T, 3, N] fold-band part (`metrics.wrinkles`' default band) of the residual of
    colors [T, R, R, 3] to their temporal mean, at the N texels of region [R, R]."""
    video = torch.from_numpy(np.asarray(colors, np.float64)).permute(0, 3, 1, 2)
    residual, mask = video - video.mean(0), torch.from_numpy(region)
    lo, hi = band_sigmas(DEFAULT_FOLD_BAND)
    return (masked_blur(residual, mask, lo) - masked_blur(residual, mask, hi))[:, :, mask]


def garment_regions(height: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(static, folding) [R, R] bool garment texels (GT fold height [T, R, R] non-zero in
    some frame), from the GT alone so every dataset is measured on the same texels:
    `static` those whose height varies least over time (lowest STATIC_QUANTILE %,
    REGION_ERODE texels inside the garment), `folding` the half that varies most."""
    garment = valid & (np.abs(height).max(0) > 1e-4)
    spread = height.std(0)
    inner = cv2.erode(garment.astype(np.uint8), np.ones((REGION_ERODE, REGION_ERODE), np.uint8)) > 0
    static = inner & (spread < np.percentile(spread[inner], STATIC_QUANTILE))
    folding = garment & (spread > np.percentile(spread[garment], 50))
    return static, folding


def texture_stability(root: Path, gt: Path) -> dict:
    """Texel drift (embedded, raw, GT), static-region fold-band energy ratio to the GT and
    fold-band correlation with the GT of a dataset's textures (module docstring)."""
    folder = root / "textures"
    index = read_texture_index(folder)
    valid = read_valid_mask(folder)
    body = load_body_model(index.body_model)
    charts = chart_labels(body.face_uv.numpy(), TexelMap.for_body(body, index.resolution).tri_id)
    frames = index.frames
    colors, observed = read_colors(folder, frames, raw=False)
    gt_colors, height = gt_texture_video(gt, frames)
    static, folding = garment_regions(height, valid)
    ours, truth = fold_band(colors, static), fold_band(gt_colors, static)
    ours_f, truth_f = fold_band(colors, folding).sum(1), fold_band(gt_colors, folding).sum(1)
    out = {
        "drift_texels": texture_drift(colors, observed, valid, charts, frames).as_dict(),
        "drift_texels_gt": texture_drift(gt_colors, observed, valid, charts, frames).as_dict(),
        "static_region_texels": int(static.sum()),
        "static_fold_energy_ratio": float(ours.square().sum(1).mean() / truth.square().sum(1).mean()),
        "fold_correlation": float(np.median([np.corrcoef(a, b)[0, 1] for a, b in zip(ours_f, truth_f)])),
        "aligned": (folder / RAW).is_dir(),
    }
    if out["aligned"]:
        raw, raw_observed = read_colors(folder, frames, raw=True)
        out["drift_texels_raw"] = texture_drift(raw, raw_observed, valid, charts, frames).as_dict()
    return out


def measure(root: Path, gt: Path | None) -> dict:
    """The texture figures of a finished dataset (`--measure`)."""
    ds = Dataset.open(root)
    gt = Path(gt) if gt is not None else Path(ds.source["path"]) / "gt"
    result = {"dataset": str(root), "gt": str(gt), "textures": texture_psnr(ds, gt),
              "texture_stability": texture_stability(root, gt)}
    print(json.dumps(result, indent=2))
    return result


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=None,
                    help="folder for the capture (kept, made once) and the dataset (default: a temp folder)")
    ap.add_argument("--detector", default="mediapipe")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3, help="timed `dyna run`s, each into a fresh dataset")
    ap.add_argument("--preset", default="demo", help="synth preset of the capture")
    ap.add_argument("--measure", type=Path, default=None,
                    help="only measure this finished dataset's textures against --gt")
    ap.add_argument("--gt", type=Path, default=None, help="GT folder for --measure (default: the "
                    "dataset's ingest source's gt/)")
    args = ap.parse_args(argv)
    if args.measure is not None:
        return measure(args.measure, args.gt)
    out = args.out or Path(tempfile.mkdtemp(prefix="bench-chain-"))
    dataset = out / "dataset"
    capture = synth_capture(preset(args.preset, seed=0, motions=TRAIN_MOTIONS), out / "capture")
    options = PipelineOptions(detector=args.detector, workers=args.workers)
    runs = []
    for _ in range(args.repeats):
        shutil.rmtree(dataset, ignore_errors=True)
        report = run_pipeline(capture, dataset, options)
        if not report.ok:
            raise SystemExit(f"dyna run failed: {report.failed}")
        runs.append(report.seconds)
    ds = Dataset.open(dataset)
    gt = capture / "gt"
    body = load_body_model("anny")
    result = {
        "notes": [f"stage_s: {args.repeats} `dyna run`s, each into a fresh dataset",
                  "marker/track/deform errors, texture PSNR: quality of the last run (one value each)"],
        "preset": args.preset,
        "frames": len(ds.frames),
        "cameras": len(ds.camera_names),
        "detector": args.detector,
        "stage_s": {stage: stats([r[stage] for r in runs]) for stage in runs[0]},
        "total_s": stats([sum(r.values()) for r in runs]),
        "markers_mm": marker_error(ds, gt),
        "track": track_error(ds, gt, body),
        "deform_surface_mm": surface_error(ds, gt),
        "textures": texture_psnr(ds, gt),
        "texture_stability": texture_stability(dataset, gt),
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
    }
    if args.out is None:
        shutil.rmtree(out, ignore_errors=True)
    write_json(RESULTS / "chain.json", result)
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
