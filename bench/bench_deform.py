"""Cloth deformation quality and speed on a `dyna synth --preset demo` capture.

Builds (once, in `--work`) the demo capture, ingests it and reconstructs its point clouds,
then runs `dyna deform` with the GT body (`--body-source gt`, deform alone) and, when
`track/body.npz` exists in the dataset, with the tracked body. Reports against the GT
clothed meshes (`gt/meshes`, same topology):

- posed surface error: |distance| of each deformed vertex to the GT surface, measured to
  the tangent plane of its nearest GT vertex (all vertices, and garment vertices where
  the GT cloth is > 1 mm), before (no cloth) and after deform; vertex-to-vertex error;
- the visual-hull cloud's own distance to the GT surface, for reference;
- chunk borders: mean frame-to-frame vertex motion on transitions inside/at chunk
  overlaps vs the median elsewhere (posed vertices, and the cloth field alone);
- seconds of the stage (wall; median, min, max of `--repeats` runs, every chunk fitted
  afresh each time) with `--workers` processes of 1 thread each; the errors are those of
  the last run (a quality figure).

    PYTHONPATH=. python bench/bench_deform.py [--work DIR] [--frames 60] [--workers 2]
        [--repeats 3]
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
from plyfile import PlyData
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _data import synth_capture
from _timing import repeat

from dynahuman_tools.body.uv_maps import vertex_normals
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.deform import DeformConfig, deformed_vertices, read_cloth, run_deform
from dynahuman_tools.deform.blend import border_rows, chunk_ranges
from dynahuman_tools.deform.io import read_body_motion
from dynahuman_tools.deform.stage import load_motion_body, pose_frames
from dynahuman_tools.io import write_text
from dynahuman_tools.recon.ply import read_point_cloud

RESULTS = Path(__file__).resolve().parent / "results"


def build_dataset(work: Path, frames: int) -> Dataset:
    from dynahuman_tools.ingest import ingest
    from dynahuman_tools.recon.frame import ReconConfig
    from dynahuman_tools.recon.stage import reconstruct
    from dynahuman_tools.synth import preset

    capture, root = synth_capture(preset("demo", frames=frames), work / "capture"), work / "dataset"
    dataset = Dataset.open(root) if (root / "dataset.json").is_file() else ingest(
        capture, root, format="easymocap", progress=False)
    reconstruct(dataset, ReconConfig(), workers=2, progress=False)
    return dataset


def forget_deform(dataset: Dataset) -> None:
    """Delete the deform outputs and forget its finished chunks (a record with other params
    drops them), so the next run fits every chunk, on the worker processes."""
    shutil.rmtree(dataset.stage_dir("deform"), ignore_errors=True)
    dataset.begin_stage("deform", {"bench": "reset"})
    dataset.interrupt_stage("deform")


def gt_mesh(capture: Path, frame: int, faces: torch.Tensor) -> tuple[np.ndarray, np.ndarray, cKDTree]:
    v = PlyData.read(str(capture / "gt" / "meshes" / f"{frame:06d}.ply"))["vertex"].data
    points = np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float32)
    normals = vertex_normals(torch.as_tensor(points)[None], faces)[0].numpy()
    return points, normals, cKDTree(points)


def surface_distance(points: np.ndarray, gt: tuple) -> np.ndarray:
    vertices, normals, tree = gt
    _, idx = tree.query(points)
    return np.abs(((points - vertices[idx]) * normals[idx]).sum(1))


def stats_mm(values: np.ndarray) -> dict:
    return {"median": round(float(np.median(values)) * 1000, 3),
            "p90": round(float(np.percentile(values, 90)) * 1000, 3)}


def evaluate(dataset: Dataset, capture: Path, source: str) -> dict:
    body, frames, after = deformed_vertices(dataset)
    motion = read_body_motion(dataset, source)
    before = pose_frames(load_motion_body(motion), motion, motion.rows(frames)).vertices.numpy()
    gt_cloth = np.load(capture / "gt" / "cloth.npz")["cloth"][frames]
    garment = np.linalg.norm(gt_cloth, axis=-1) > 0.001
    errors = {k: [] for k in ("before", "after", "before_garment", "after_garment", "vertex", "cloud")}
    for i, frame in enumerate(frames):
        gt = gt_mesh(capture, frame, body.faces)
        e_before, e_after = surface_distance(before[i], gt), surface_distance(after[i], gt)
        errors["before"].append(e_before)
        errors["after"].append(e_after)
        errors["before_garment"].append(e_before[garment[i]])
        errors["after_garment"].append(e_after[garment[i]])
        errors["vertex"].append(np.linalg.norm(after[i] - gt[0], axis=1))
        cloud = dataset.stage_dir("recon") / f"{frame:06d}.ply"
        if i % 5 == 0 and cloud.is_file():
            errors["cloud"].append(surface_distance(read_point_cloud(cloud).points, gt))
    out = {f"surface_{k}_mm": stats_mm(np.concatenate(v)) for k, v in errors.items() if k != "vertex" and v}
    out["vertex_to_vertex_after_mm"] = stats_mm(np.concatenate(errors["vertex"]))
    cloth = read_cloth(dataset.root / "deform" / "cloth.npz")
    config = DeformConfig()
    borders = border_rows(chunk_ranges(len(frames), config.chunk_frames, config.chunk_overlap))
    for name, seq in (("posed", after), ("cloth", cloth.cloth)):
        motion_per_step = np.linalg.norm(np.diff(seq, axis=0), axis=-1).mean(1)
        inside = np.setdiff1d(np.arange(len(motion_per_step)), borders)
        # one chunk (short sequences) has no borders: no ratio
        has_both = len(borders) and len(inside)
        ratio = motion_per_step[borders].max() / np.median(motion_per_step[inside]) if has_both else None
        out[f"border_motion_ratio_{name}"] = None if ratio is None else round(float(ratio), 3)
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=None,
                        help="keep the capture and dataset here and reuse them (default: a temp folder)")
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    work = args.work or Path(tempfile.mkdtemp(prefix="bench-deform-"))
    dataset = build_dataset(work, args.frames)
    capture = Path(dataset.source["path"])
    sources = ["gt"] + (["track"] if (dataset.root / "track" / "body.npz").is_file() else [])
    results = {"notes": [f"stage_s: {args.repeats} runs per body source, every chunk fitted afresh",
                         "surface errors, border ratios: quality of the last run (one value, not a timing)"],
               "preset": "demo", "frames": len(dataset.frames), "workers": args.workers,
               "torch_threads_per_worker": 1, "cores": os.cpu_count(), "runs": {}}
    for source in sources:
        load = os.getloadavg()[0]
        seconds, result = repeat(
            lambda source=source: run_deform(dataset, DeformConfig(), body_source=source, workers=args.workers,
                                             progress=False),
            args.repeats, setup=lambda: forget_deform(dataset))
        run = {"stage_s": seconds, "s_per_frame_median": round(seconds["median_s"] / len(dataset.frames), 3),
               "load_average_at_start": round(load, 2), "summary": result.summary}
        run.update(evaluate(dataset, capture, source))
        results["runs"][source] = run
        print(f"[{source}] {run['s_per_frame_median']} s/frame (load {load:.1f}); surface error all "
              f"{run['surface_before_mm']} → {run['surface_after_mm']} mm; garment "
              f"{run['surface_before_garment_mm']} → {run['surface_after_garment_mm']} mm; cloud vs GT "
              f"{run.get('surface_cloud_mm')}; border ratio posed {run['border_motion_ratio_posed']}, "
              f"cloth {run['border_motion_ratio_cloth']}")
    if args.work is None:
        shutil.rmtree(work, ignore_errors=True)
    RESULTS.mkdir(exist_ok=True)
    write_text(RESULTS / "deform.json", json.dumps(results, indent=2) + "\n")
    return results


if __name__ == "__main__":
    main()
