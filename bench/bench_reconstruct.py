"""Point clouds of `dyna reconstruct` vs the synthetic capture's GT clothed meshes.

Accuracy: distance of each reconstructed point to the GT surface. Completeness: distance
of GT surface samples to the nearest reconstructed point. Both are point-to-plane
distances against a dense sampling of the other side, which is exact to well under a
millimetre at the sampling density used here. Speed: `--repeats` runs of the stage, each on
a fresh copy of the ingested dataset (median, min, max); the accuracy figures are those of
the last run (the reconstruction is deterministic).

    python bench/bench_reconstruct.py [--preset demo] [--frames 6] [--workers 2] [--repeats 3]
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
import trimesh
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import repeat  # noqa: E402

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
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="bench-recon-"))
    synthesize(work / "capture", preset(args.preset, frames=args.frames))
    ingest(work / "capture", work / "ingested", format="easymocap", workers=args.workers)

    def fresh_copy():
        shutil.rmtree(work / "dataset", ignore_errors=True)
        shutil.copytree(work / "ingested", work / "dataset")

    def run():
        ds = Dataset.open(work / "dataset")
        reconstruct(ds, ReconConfig(voxel=args.voxel), workers=args.workers, progress=False)
        return ds

    seconds, ds = repeat(run, args.repeats, setup=fresh_copy)
    frames = len(ds.frames)
    acc, comp = [], []
    for frame in ds.frames:
        cloud = read_point_cloud(cloud_path(ds, frame))
        gt = trimesh.load(work / "capture" / "gt" / "meshes" / f"{frame:06d}.ply", process=False)
        acc.append(surface_distances(cloud.points.astype(np.float64), gt))
        comp.append(completeness(cloud.points, gt))
    acc, comp = np.concatenate(acc) * 1000, np.concatenate(comp) * 1000
    result = {
        "notes": [f"stage_s: {args.repeats} runs on fresh copies of the dataset",
                  "accuracy/completeness: quality of the last run's clouds (one value, not a timing)"],
        "preset": args.preset,
        "frames": len(ds.frames),
        "cameras": len(ds.camera_names),
        "voxel_m": args.voxel,
        "accuracy_mm": {"median": float(np.median(acc)), "p90": float(np.percentile(acc, 90))},
        "completeness_mm": {"median": float(np.median(comp)), "p90": float(np.percentile(comp, 90))},
        "stage_s": seconds,
        "s_per_frame_median": seconds["median_s"] / frames,
        "workers": args.workers,
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
    }
    shutil.rmtree(work, ignore_errors=True)
    write_json(RESULTS / "reconstruct.json", result)
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
