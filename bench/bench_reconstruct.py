"""Point clouds of `dyna reconstruct` vs the synthetic capture's GT clothed meshes.

Accuracy: distance of each reconstructed point to the GT surface. Completeness: distance
of GT surface samples to the nearest reconstructed point. Both are point-to-plane
distances against a dense sampling of the other side, which is exact to well under a
millimetre at the sampling density used here.

    python bench/bench_reconstruct.py [--preset demo] [--frames 6] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dynahuman_tools.dataset import Dataset  # noqa: E402
from dynahuman_tools.ingest import ingest  # noqa: E402
from dynahuman_tools.io import write_json  # noqa: E402
from dynahuman_tools.recon import ReconConfig  # noqa: E402
from dynahuman_tools.recon.ply import read_point_cloud  # noqa: E402
from dynahuman_tools.recon.stage import cloud_path, reconstruct  # noqa: E402
from dynahuman_tools.synth import preset, synthesize  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def surface_distances(points: np.ndarray, mesh: trimesh.Trimesh, samples: int = 400_000) -> np.ndarray:
    """[N] unsigned point-to-surface distances (nearest dense sample, then its tangent plane)."""
    surf, faces = trimesh.sample.sample_surface_even(mesh, samples, seed=0)
    normals = mesh.face_normals[faces]
    _, idx = cKDTree(surf).query(points)
    return np.abs(np.einsum("nd,nd->n", points - surf[idx], normals[idx]))


def completeness(points: np.ndarray, mesh: trimesh.Trimesh, samples: int = 50_000) -> np.ndarray:
    """[M] distance of GT surface samples to the nearest reconstructed point."""
    surf, _ = trimesh.sample.sample_surface_even(mesh, samples, seed=1)
    dist, _ = cKDTree(points).query(surf)
    return dist


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="demo")
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--voxel", type=float, default=ReconConfig.voxel)
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="bench-recon-"))
    synthesize(work / "capture", preset(args.preset, frames=args.frames))
    ds = ingest(work / "capture", work / "dataset", format="easymocap", workers=args.workers)
    ds = Dataset.open(work / "dataset")
    start = time.perf_counter()
    report = reconstruct(ds, ReconConfig(voxel=args.voxel), workers=args.workers, progress=False)
    seconds = time.perf_counter() - start
    acc, comp = [], []
    for frame in ds.frames:
        cloud = read_point_cloud(cloud_path(ds, frame))
        gt = trimesh.load(work / "capture" / "gt" / "meshes" / f"{frame:06d}.ply", process=False)
        acc.append(surface_distances(cloud.points.astype(np.float64), gt))
        comp.append(completeness(cloud.points, gt))
    acc, comp = np.concatenate(acc) * 1000, np.concatenate(comp) * 1000
    result = {
        "preset": args.preset,
        "frames": len(ds.frames),
        "cameras": len(ds.camera_names),
        "voxel_m": args.voxel,
        "accuracy_mm": {"median": float(np.median(acc)), "p90": float(np.percentile(acc, 90))},
        "completeness_mm": {"median": float(np.median(comp)), "p90": float(np.percentile(comp, 90))},
        "seconds_per_frame": seconds / max(report.done, 1),
        "workers": args.workers,
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    write_json(RESULTS / "reconstruct.json", result)
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
