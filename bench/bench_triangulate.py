"""Triangulation accuracy and speed: our batched RANSAC DLT vs pycolmap's estimator.

Synthetic camera rings (8, 16 and 40 views, 1000² px, f = 900 px, radius 3 m), points in
a body-sized box, 1 px Gaussian pixel noise and 20% outlier observations (30-200 px off).
pycolmap runs `estimate_triangulation` point by point with pixel reprojection residuals
and the same threshold. Both are timed `--repeats` times (median, min, max). With
`--detector-dataset DS` (an ingested `dyna synth` capture),
also runs `dyna markers --detector mediapipe` on it and reports the per-keypoint 3D error
against the GT markers (one run: an optional quality check). Writes `bench/results/triangulate.json`.

    PYTHONPATH=. python bench/bench_triangulate.py [--points 20000] [--repeats 3]
        [--detector-dataset data/demo --detector-frames 0:60:6]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import repeat

from dynahuman_tools.camera import look_at
from dynahuman_tools.io import write_text
from dynahuman_tools.markers.triangulate import triangulate_cameras

RESULTS = Path(__file__).resolve().parent / "results"


def ring(n: int):
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return [look_at(f"c{i}", [3 * np.cos(a), 3 * np.sin(a), 1.0 + 0.4 * (i % 2)], [0, 0, 0.9],
                    [0, 0, 1], focal=900.0, width=1000, height=1000) for i, a in enumerate(angles)]


def observations(cams, n: int, rng, noise: float, outlier_rate: float):
    points = rng.uniform([-0.4, -0.4, 0.05], [0.4, 0.4, 1.8], (n, 3))
    kp = np.zeros((n, len(cams), 3))
    for v, cam in enumerate(cams):
        kp[:, v, :2] = cam.project(points) + rng.normal(0, noise, (n, 2))
    kp[..., 2] = rng.uniform(0.5, 1.0, kp.shape[:2])
    out = rng.random(kp.shape[:2]) < outlier_rate
    angle, offset = rng.uniform(0, 2 * np.pi, out.sum()), rng.uniform(30, 200, out.sum())
    kp[out, :2] += np.stack([np.cos(angle), np.sin(angle)], 1) * offset[:, None]
    return points, kp


def pycolmap_triangulate(kp: np.ndarray, cams, thresh: float) -> np.ndarray:
    import pycolmap

    options = pycolmap.EstimateTriangulationOptions()
    options.residual_type = pycolmap.TriangulationResidualType.REPROJECTION_ERROR
    options.ransac.max_error = thresh
    options.ransac.random_seed = 0
    # COLMAP puts the image origin at the top-left corner, ours at the first pixel's
    # centre: the same shift for principal point and observations, so it cancels.
    pc_cams = [pycolmap.Camera(model="PINHOLE", width=c.width, height=c.height,
                               params=[c.fx, c.fy, c.cx, c.cy]) for c in cams]
    poses = [pycolmap.Rigid3d(pycolmap.Rotation3d(c.R), c.t) for c in cams]
    out = np.full((len(kp), 3), np.nan)
    for i in range(len(kp)):
        r = pycolmap.estimate_triangulation(kp[i, :, :2], poses, pc_cams, options)
        if r is not None:
            out[i] = r["xyz"]
    return out


def _errors(est: np.ndarray, gt: np.ndarray) -> dict:
    e = np.linalg.norm(est - gt, axis=1) * 1000
    e = np.where(np.isfinite(e), e, np.inf)
    return {"median_mm": float(np.median(e)), "p90_mm": float(np.percentile(e, 90)),
            "failed": int(np.isinf(e).sum())}


def run_case(views: int, n: int, colmap_n: int, repeats: int, thresh: float, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    cams = ring(views)
    points, kp = observations(cams, n, rng, noise=1.0, outlier_rate=0.2)
    t_ours, tri = repeat(lambda: triangulate_cameras(kp, cams, reproj_thresh=thresh), repeats)
    est = np.where(tri.accepted[:, None], tri.points, np.nan)
    # The synthetic confidences carry no information, so weighting by them costs a little
    # accuracy; with unit confidences the refit is the plain (unweighted) estimate.
    unit = kp.copy()
    unit[..., 2] = 1.0
    tri_unit = triangulate_cameras(unit, cams, reproj_thresh=thresh)
    sub = slice(0, colmap_n)
    t_col, col = repeat(lambda: pycolmap_triangulate(kp[sub], cams, thresh), repeats)
    return {
        "views": views, "points": n, "noise_px": 1.0, "outlier_rate": 0.2, "thresh_px": thresh,
        "ours": {**_errors(est, points), "points_per_s": n / t_ours["median_s"], "seconds": t_ours},
        "ours_same_points_as_pycolmap": _errors(est[sub], points[sub]),
        "ours_unit_confidence": _errors(np.where(tri_unit.accepted[:, None], tri_unit.points, np.nan), points),
        "pycolmap": {**_errors(col, points[sub]), "points": colmap_n,
                     "points_per_s": colmap_n / t_col["median_s"], "seconds": t_col},
    }


def detector_case(dataset_dir: str, frames_spec: str) -> dict:
    """mediapipe markers on an ingested synthetic capture vs its GT: per-keypoint 3D error."""
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.markers import COCO17_FEET, MarkersConfig, run_markers
    from dynahuman_tools.markers.detect import read_gt_markers

    ds = Dataset.open(dataset_dir)
    start, stop, step = (int(p) for p in frames_spec.split(":"))
    frames = [f for f in ds.frames if start <= f < stop][::step]
    t = time.perf_counter()
    result = run_markers(ds, MarkersConfig(detector="mediapipe"), frames=frames, progress=False)
    seconds = time.perf_counter() - t
    gt_frames, gt = read_gt_markers(Path(ds.source["path"]) / "gt" / "markers3d.npz")
    gt = gt[[int(np.flatnonzero(gt_frames == f)[0]) for f in frames]]
    markers = np.load(result.markers3d, allow_pickle=False)["markers"]
    err = np.linalg.norm(markers[..., :3] - gt[..., :3], axis=-1) * 1000
    ok = markers[..., 3] > 0
    per_kp = {name: {"median_mm": float(np.median(err[:, k][ok[:, k]])) if ok[:, k].any() else None,
                     "p90_mm": float(np.percentile(err[:, k][ok[:, k]], 90)) if ok[:, k].any() else None,
                     "accepted": float(ok[:, k].mean())}
              for k, name in enumerate(COCO17_FEET.names)}
    return {
        "dataset": str(dataset_dir), "frames": len(frames), "cameras": len(ds.camera_names),
        "median_mm": float(np.median(err[ok])), "p90_mm": float(np.percentile(err[ok], 90)),
        "accepted": float(ok.mean()), "seconds": seconds,
        "seconds_per_image": seconds / (len(frames) * len(ds.camera_names)),
        "per_keypoint": per_kp, "cameras_px": result.summary["cameras"],
        "warnings": result.summary["warnings"],
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=20000)
    ap.add_argument("--colmap-points", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--thresh", type=float, default=10.0)
    ap.add_argument("--detector-dataset", help="ingested `dyna synth` capture for the detector case")
    ap.add_argument("--detector-frames", default="0:60:6", help="START:STOP:STEP frames to detect")
    args = ap.parse_args(argv)
    # A first call compiles (or loads the cached) numba kernel outside the timings.
    triangulate_cameras(np.zeros((1, 2, 3)), ring(2))
    cases = [run_case(v, args.points, args.colmap_points, args.repeats, args.thresh) for v in (8, 16, 40)]
    result = {"notes": ["errors: quality (deterministic given the seed); points_per_s from median seconds",
                        "detector (opt-in, --detector-dataset): one run"],
              "cores": os.cpu_count(), "omp_threads": os.environ.get("OMP_NUM_THREADS"),
              "numba_threads": numba.get_num_threads(), "repeats": args.repeats, "cases": cases}
    if args.detector_dataset:
        result["detector"] = detector_case(args.detector_dataset, args.detector_frames)
    print(f"{'views':>5} {'method':>9} {'median mm':>10} {'p90 mm':>8} {'points/s':>10}")
    for c in cases:
        for name in ("ours", "pycolmap"):
            r = c[name]
            print(f"{c['views']:>5} {name:>9} {r['median_mm']:>10.2f} {r['p90_mm']:>8.2f} "
                  f"{r['points_per_s']:>10.0f}")
    if "detector" in result:
        d = result["detector"]
        print(f"mediapipe on {d['dataset']}: 3D median {d['median_mm']:.1f} mm, p90 {d['p90_mm']:.1f} mm, "
              f"{d['seconds_per_image']:.2f} s/image")
    write_text(RESULTS / "triangulate.json", json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
