"""Benchmark of `dyna track`: joint error per step, chunk-border continuity, speed.

Two sequences:

- "demo": a `dyna synth --preset demo` capture (60 frames, clothed subject), ingested, GT
  markers triangulated by `dyna markers --detector gt`, then Gaussian noise added to the
  3D markers; point clouds from `dyna reconstruct` (visual hull of the clothed subject).
- "long": a synthetic sequence without rendering (`track.synthetic`, 300 frames, walk →
  squat → turn → reach, noisy markers, noisy unclothed-body points): 3 chunks, so chunk
  borders can be measured.

MPJPE is over all joints of the body model, against the GT pose and shape. Border
continuity: the mean per-vertex motion between consecutive frames at each chunk border
(the first frame of each overlap and the frame after it), divided by its median elsewhere.

Speed: `--repeats` runs of `dyna track` per sequence, each on a fresh copy of the prepared
dataset (median, min, max); the errors are those of the last run (a quality figure).

    PYTHONPATH=. .venv/bin/python bench/bench_track.py [--skip-demo] [--skip-long] [--frames 300]
        [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from _data import synth_capture  # noqa: E402
from _timing import repeat  # noqa: E402

RESULTS = ROOT / "bench" / "results" / "track.json"


def _dyna(*args: str) -> None:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    subprocess.run([sys.executable, "-m", "cli.main", *args], check=True, cwd=ROOT, env=env,
                   stdout=subprocess.DEVNULL)


def _joints(body, pose, shape, transl) -> np.ndarray:
    with torch.no_grad():
        out = body(torch.as_tensor(pose, dtype=torch.float32), torch.as_tensor(shape, dtype=torch.float32)[None],
                   torch.as_tensor(transl, dtype=torch.float32))
    return out.joints.numpy()


def _vertex_motion(body, pose, shape, transl) -> np.ndarray:
    with torch.no_grad():
        out = body(torch.as_tensor(pose, dtype=torch.float32), torch.as_tensor(shape, dtype=torch.float32)[None],
                   torch.as_tensor(transl, dtype=torch.float32))
    return out.vertices.diff(dim=0).norm(dim=-1).mean(1).numpy()


def step_mpjpe(body, dataset_root: Path, gt_joints: np.ndarray) -> dict[str, float]:
    """MPJPE (mm) of the step-1, step-2 and final (step-3) results on disk."""
    from dynahuman_tools.track.io import read_track_result

    track_dir = dataset_root / "track"
    result = read_track_result(track_dir / "body.npz")
    step1 = np.load(track_dir / "step1.npz")
    parts = [np.load(p) for p in sorted((track_dir / "step2").glob("*.npz"))]
    step2 = {k: np.concatenate([p[k] for p in parts]) for k in ("pose", "transl")}
    out = {}
    for name, (pose, transl) in {"step1": (step1["pose"], step1["transl"]),
                                 "step2": (step2["pose"], step2["transl"]),
                                 "step3": (result.pose, result.transl)}.items():
        error = np.linalg.norm(_joints(body, pose, result.shape, transl) - gt_joints, axis=-1)
        out[name] = round(float(error.mean() * 1000), 2)
    return out


def border_ratio(body, result, config) -> dict:
    from dynahuman_tools.track.step3 import chunk_ranges

    motion = _vertex_motion(body, result.pose, result.shape, result.transl)
    ranges = chunk_ranges(len(result.frames), config.chunk_frames, config.chunk_overlap)
    borders = sorted({i for a, b in ranges[1:] for i in (a - 1, a)} | {i for a, b in ranges[:-1] for i in (b - 1, b)})
    borders = [i for i in borders if 0 <= i < len(motion)]
    if not borders:
        return {"chunks": len(ranges), "ratio": None}
    elsewhere = np.delete(motion, borders)
    return {"chunks": len(ranges), "ratio": round(float(motion[borders].max() / np.median(elsewhere)), 3),
            "border_frames": borders}


def run_track(prepared: Path, root: Path, config, workers: int, repeats: int) -> tuple[dict, object]:
    """Timings of `repeats` tracks, each on a fresh copy of `prepared` at `root`; last result."""
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.track import read_track_result, track

    def fresh_copy():
        shutil.rmtree(root, ignore_errors=True)
        shutil.copytree(prepared, root)

    def run():
        report = track(Dataset.open(root), config, workers=workers, progress=False)
        assert report.ok, report.steps

    seconds, _ = repeat(run, repeats, setup=fresh_copy)
    return seconds, read_track_result(root / "track" / "body.npz")


def _speed(seconds: dict, frames: int) -> dict:
    return {"frames": frames, "track_s": seconds, "s_per_frame_median": round(seconds["median_s"] / frames, 3)}


def bench_long(frames: int, work: Path, workers: int, repeats: int) -> dict:
    from dynahuman_tools.body import load_body_model
    from dynahuman_tools.camera import look_at
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.io import write_npz
    from dynahuman_tools.recon.ply import write_point_cloud
    from dynahuman_tools.recon.surface import PointCloud
    from dynahuman_tools.track import TrackConfig
    from dynahuman_tools.track.synthetic import synthetic_sequence

    body = load_body_model("anny")
    shape = np.array([0.35, 0.45, 0.6, 0.55, 0.4, 0.55], np.float32)
    seq = synthetic_sequence(body, frames, ("walk", "squat", "turn", "reach"), shape=shape,
                             marker_noise=0.01, point_noise=0.004, points=3000, seed=11)
    root = work / "long_prepared"
    camera = look_at("cam0", np.array([0.0, -4.0, 1.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]),
                     focal=300.0, width=64, height=64)
    Dataset.create(root, subject="long", fps=30.0, frames=list(range(frames)), cameras={"cam0": camera},
                   source={"kind": "bench_track"}, up_axis="+z")
    write_npz(root / "markers" / "markers3d.npz", frames=seq.frames, markers=seq.markers,
              names=np.array(body.marker_layouts()["coco17_feet"]), layout=np.array("coco17_feet"))
    for f, scan in enumerate(seq.scans):
        write_point_cloud(root / "recon" / f"{f:06d}.ply",
                          PointCloud(scan.points, scan.normals, np.zeros_like(scan.points, np.uint8)))
    config = TrackConfig()
    seconds, result = run_track(root, work / "long", config, workers, repeats)
    return {**_speed(seconds, frames), "marker_noise_m": 0.01, "mpjpe_mm": step_mpjpe(body, work / "long", seq.joints),
            "border": border_ratio(body, result, config)}


def bench_demo(work: Path, noise: float, workers: int, repeats: int, preset: str) -> dict:
    from dynahuman_tools.body import load_body_model
    from dynahuman_tools.io import write_npz
    from dynahuman_tools.synth import preset as synth_preset
    from dynahuman_tools.track import TrackConfig

    capture, root = synth_capture(synth_preset(preset), work / "demo_capture"), work / "demo_prepared"
    for args in (("ingest", str(capture), str(root), "--format", "easymocap"),
                 ("markers", str(root), "--detector", "gt", "--gt", str(capture / "gt" / "markers3d.npz")),
                 ("reconstruct", str(root), "--workers", "2")):
        _dyna(*args)
    markers_path = root / "markers" / "markers3d.npz"
    with np.load(markers_path) as z:
        arrays = {k: z[k] for k in z.files}
    rng = np.random.default_rng(0)
    arrays["markers"][..., :3] += rng.normal(0.0, noise, arrays["markers"][..., :3].shape).astype(np.float32)
    write_npz(markers_path, **arrays)
    gt = np.load(capture / "gt" / "body.npz")
    body = load_body_model("anny")
    gt_joints = _joints(body, gt["pose"], gt["shape"], gt["transl"])
    config = TrackConfig()
    seconds, result = run_track(root, work / "demo", config, workers, repeats)
    return {**_speed(seconds, len(result.frames)), "preset": preset, "marker_noise_m": noise,
            "mpjpe_mm": step_mpjpe(body, work / "demo", gt_joints),
            "median_points_step3_mm": round(float(np.nanmedian(result.residuals["residual_points_step3"])) * 1000, 2)}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300, help="frames of the long sequence")
    parser.add_argument("--skip-demo", action="store_true", help="skip the rendered demo capture")
    parser.add_argument("--skip-long", action="store_true", help="skip the long synthetic sequence")
    parser.add_argument("--noise", type=float, default=0.01, help="marker noise (m) on the demo")
    parser.add_argument("--workers", type=int, default=2, help="track worker processes (steps 2, 3)")
    parser.add_argument("--repeats", type=int, default=3, help="timed track runs per sequence")
    parser.add_argument("--preset", default="demo", help="synth preset of the rendered sequence")
    args = parser.parse_args(argv)
    results = {"notes": [f"track_s: {args.repeats} runs per sequence on fresh copies of its dataset",
                         "MPJPE, residuals, border ratio: quality of the last run (one value, not a timing)"],
               "cores": os.cpu_count(), "workers": args.workers,
               "torch_threads": "1 per process (dynahuman_tools.track.stage.single_threaded)",
               "load_average_at_start": round(os.getloadavg()[0], 2)}
    with tempfile.TemporaryDirectory(prefix="bench_track_") as tmp:
        if not args.skip_long:
            results["long"] = bench_long(args.frames, Path(tmp), args.workers, args.repeats)
        if not args.skip_demo:
            results["demo"] = bench_demo(Path(tmp), args.noise, args.workers, args.repeats, args.preset)
    results["load_average_at_end"] = round(os.getloadavg()[0], 2)
    print(f"{'sequence':<8} {'frames':>6} {'s/frame':>8} {'MPJPE step1/2/3 (mm)':>24} {'border ratio':>13}")
    for name in ("long", "demo"):
        if name in results:
            r = results[name]
            m = r["mpjpe_mm"]
            ratio = r.get("border", {}).get("ratio")
            print(f"{name:<8} {r['frames']:>6} {r['s_per_frame_median']:>8.3f} "
                  f"{m['step1']:>8} /{m['step2']:>6} /{m['step3']:>6} {str(ratio):>13}")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    from dynahuman_tools.io import write_json

    write_json(RESULTS, results)
    return results


if __name__ == "__main__":
    main()
