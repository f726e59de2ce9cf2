"""The whole capture-processing chain on the demo capture, measured against its ground truth.

Synthesizes the demo's training subject (`dyna synth --preset demo`, walk → turn → reach) once,
then runs `dyna run` on it — ingest → reconstruct → markers (built-in detector) → track →
deform → embed-textures — `--repeats` times, each into a fresh dataset, and reports the
wall time per stage (median, min, max) and the error the last run leaves against the
synthetic capture's exact ground truth (quality figures: one value each):

- markers: 3D marker error (median / p90, accepted markers);
- track: MPJPE over all joints (the same body model as the GT) and per-vertex error;
- deform: posed clothed surface error vs the GT clothed mesh (point-to-plane, median/p90);
- textures: PSNR of the embedded textures vs the GT textures over observed texels.

    python bench/bench_chain.py [--out DIR] [--detector mediapipe] [--repeats 3] [--preset demo]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _data import synth_capture  # noqa: E402
from _timing import stats  # noqa: E402

from avatardyn_models.demo import TRAIN_MOTIONS  # noqa: E402
from dynahuman_tools.body import load_body_model  # noqa: E402
from dynahuman_tools.dataset import Dataset  # noqa: E402
from dynahuman_tools.deform import deformed_vertices  # noqa: E402
from dynahuman_tools.io import write_json  # noqa: E402
from dynahuman_tools.run.pipeline import PipelineOptions, run_pipeline  # noqa: E402
from dynahuman_tools.synth import preset  # noqa: E402
from dynahuman_tools.texture.exr import read_exr  # noqa: E402
from dynahuman_tools.track.io import read_track_result  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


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


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=None,
                    help="folder for the capture (kept, made once) and the dataset (default: a temp folder)")
    ap.add_argument("--detector", default="mediapipe")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3, help="timed `dyna run`s, each into a fresh dataset")
    ap.add_argument("--preset", default="demo", help="synth preset of the capture")
    args = ap.parse_args(argv)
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
