"""Benchmark of `dyna track`: joint error per step, chunk-border continuity, speed.

Three kinds of sequence:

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

- "fast<fps>": the `dyna synth --preset fast<fps>` captures (the same 2.4 s of arm swings
  at 2.5 Hz, kicks, fast half turns and jumps at 10, 15, 25, 30, 60 fps; 12 cameras,
  320²) through `dyna ingest --fps <fps>`, `dyna reconstruct`, `dyna markers` (each of
  `--detectors`: the built-in `mediapipe`, and `gt`, the GT markers projected, as a
  reference) and `dyna track` — the stages of `dyna run` up to the tracking, run one by
  one. Per step (step 1, step 2, step 3 = `track/body.npz`): MPJPE and the vertex
  correspondence error (each tracked body vertex against the same vertex of the GT body,
  the unclothed Anny body of `gt/body.npz`) as median and p90 over frames × vertices, for
  all vertices and per body part group (`track.evaluate.body_part_vertices`: the dominant
  skinning bone); frames whose step-3 marker or point residual is above the guard
  max(1.25 × step 2, step 2 + 3 mm), and frames whose step-3 mean vertex error is; whether
  issue 18's goal holds (final median ≤ 15 mm and p90 ≤ 40 mm on each of its groups). One
  run per fps (a quality figure; the stage times are single runs too), with the commit and
  the uncommitted files of `dynahuman_tools/track` it ran on.

    PYTHONPATH=. .venv/bin/python bench/bench_track.py [--skip-demo] [--skip-long] [--frames 300]
        [--repeats 3] [--fast 10,15,25,30,60 | --skip-fast] [--detectors mediapipe,gt]
        [--cameras 12] [--resolution 320]

bench/results/track.json keeps the sections (and fps entries) of a run that this one skips.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from _data import synth_capture  # noqa: E402
from _timing import repeat  # noqa: E402

RESULTS = ROOT / "bench" / "results" / "track.json"
_TRACK_AGAIN = "run the benchmark again (it re-tracks from scratch)"
FAST_FPS = (10, 15, 25, 30, 60)
DETECTORS = ("mediapipe", "gt")
# A step-3 frame is worse than step 2 beyond issue 18's guard when its value exceeds this.
GUARD_RATIO, GUARD_MARGIN_M = 1.25, 0.003
# Issue 18's goal for the final vertex error (mm) on each of its body part groups.
GOAL_MEDIAN_MM, GOAL_P90_MM = 15.0, 40.0
GOAL_GROUPS = ("torso", "upper_arms", "lower_arms", "hands", "thighs", "shins", "feet")


def _dyna(*args: str) -> None:
    """Run `dyna *args`; on failure raise with the end of its output (what says why)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    done = subprocess.run([sys.executable, "-m", "cli.main", *args], cwd=ROOT, env=env,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"dyna {' '.join(args)} exited {done.returncode}:\n{done.stdout[-3000:]}")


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


def step_motions(dataset_root: Path) -> tuple[object, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """(track result, {step: (pose [F, J, 3], transl [F, 3])}) of the step-1, step-2 and
    final (step-3, blended) results on disk; all steps share the result's shape."""
    from dynahuman_tools.io import read_npz
    from dynahuman_tools.track.io import read_track_result

    track_dir = dataset_root / "track"
    result = read_track_result(track_dir / "body.npz")
    step1 = read_npz(track_dir / "step1.npz", fix=_TRACK_AGAIN)
    parts = [read_npz(p, fix=_TRACK_AGAIN) for p in sorted((track_dir / "step2").glob("*.npz"))]
    step2 = {k: np.concatenate([p[k] for p in parts]) for k in ("pose", "transl")}
    return result, {"step1": (step1["pose"], step1["transl"]),
                    "step2": (step2["pose"], step2["transl"]),
                    "step3": (result.pose, result.transl)}


def step_mpjpe(body, dataset_root: Path, gt_joints: np.ndarray) -> dict[str, float]:
    """MPJPE (mm) of the step-1, step-2 and final (step-3) results on disk."""
    result, steps = step_motions(dataset_root)
    out = {}
    for name, (pose, transl) in steps.items():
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


def _stats_mm(errors: np.ndarray) -> dict[str, float]:
    """{"median", "p90"} in mm of distances (m) of any shape."""
    return {"median": round(float(np.median(errors)) * 1000, 1),
            "p90": round(float(np.percentile(errors, 90)) * 1000, 1)}


def posed(body, shape: np.ndarray, pose: np.ndarray, transl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(vertices [F, V, 3], joints [F, J, 3]) of the body at `pose` [F, J, 3], `transl` [F, 3]."""
    from dynahuman_tools.track.evaluate import posed_bodies

    vertices, joints = [], []
    for _, out in posed_bodies(body, shape, pose, transl):
        vertices.append(out.vertices.numpy())
        joints.append(out.joints.numpy())
    return np.concatenate(vertices), np.concatenate(joints)


def beyond_guard(step2: np.ndarray, step3: np.ndarray) -> int:
    """Frames whose step-3 value [F] exceeds max(1.25 × step 2, step 2 + 3 mm) (NaN: no)."""
    with np.errstate(invalid="ignore"):
        return int(np.sum(step3 > np.maximum(GUARD_RATIO * step2, step2 + GUARD_MARGIN_M)))


def step_errors(body, dataset_root: Path, gt: dict[str, np.ndarray], groups: dict[str, np.ndarray]) -> dict:
    """Per step: MPJPE (mm), vertex correspondence error (median, p90 mm) over all vertices
    and per part group, against `gt` {"frames", "vertices", "joints"}; whether issue 18's
    goal holds; the frames that step 3 makes worse than step 2 beyond the guard (residuals,
    and GT vertex error); the final mean vertex error per frame."""
    result, steps = step_motions(dataset_root)
    rows = np.searchsorted(gt["frames"], result.frames)
    out, frame_error = {}, {}
    for name, (pose, transl) in steps.items():
        vertices, joints = posed(body, result.shape, pose, transl)
        error = np.linalg.norm(vertices - gt["vertices"][rows], axis=-1)
        frame_error[name] = error.mean(1)
        out[name] = {"mpjpe_mm": round(float(np.linalg.norm(joints - gt["joints"][rows], axis=-1).mean()) * 1000, 1),
                     "vertex_mm": {"all": _stats_mm(error),
                                   **{g: _stats_mm(error[:, idx]) for g, idx in groups.items()}}}
    final = out["step3"]["vertex_mm"]
    out["goal_issue18"] = {"met": all(final[g]["median"] <= GOAL_MEDIAN_MM and final[g]["p90"] <= GOAL_P90_MM
                                      for g in GOAL_GROUPS),
                           "failing": [g for g in GOAL_GROUPS if final[g]["median"] > GOAL_MEDIAN_MM
                                       or final[g]["p90"] > GOAL_P90_MM]}
    r = result.residuals
    out["frames_beyond_guard"] = {
        "markers": beyond_guard(r["residual_markers_step2"], r["residual_markers_step3"]),
        "points": beyond_guard(r["residual_points_step2"], r["residual_points_step3"]),
        "gt_vertex_error": beyond_guard(frame_error["step2"], frame_error["step3"]),
        "of": len(result.frames)}
    # Where a run fails: the final mean vertex error of each frame (mm).
    out["step3_frame_mean_vertex_mm"] = [round(float(e) * 1000, 1) for e in frame_error["step3"]]
    return out


def _timed_dyna(seconds: dict[str, float], name: str, *args: str) -> None:
    start = time.perf_counter()
    _dyna(*args)
    seconds[name] = round(time.perf_counter() - start, 1)


def bench_fast(fps: int, work: Path, detectors: list[str], workers: int, **sizes: int | None) -> dict:
    """One `fast<fps>` capture (`sizes`: cameras, resolution overrides): synth → ingest →
    reconstruct, then markers → track with each detector on its own copy of the dataset;
    per-step errors (`step_errors`)."""
    from dynahuman_tools.body import load_body_model
    from dynahuman_tools.io import read_npz
    from dynahuman_tools.synth import preset as synth_preset
    from dynahuman_tools.track.evaluate import body_part_vertices

    name = f"fast{fps}"
    config = synth_preset(name, **sizes)
    seconds: dict[str, float] = {}
    start = time.perf_counter()
    capture = synth_capture(config, work / f"{name}_capture")
    seconds["synth"] = round(time.perf_counter() - start, 1)
    prepared = work / f"{name}_prepared"
    _timed_dyna(seconds, "ingest", "ingest", str(capture), str(prepared), "--format", "easymocap",
                "--fps", str(config.fps))
    _timed_dyna(seconds, "reconstruct", "reconstruct", str(prepared), "--workers", str(workers))
    body = load_body_model("anny")
    truth = read_npz(capture / "gt" / "body.npz", fix="delete the capture and run the benchmark again")
    vertices, joints = posed(body, truth["shape"], truth["pose"], truth["transl"])
    gt = {"frames": truth["frames"], "vertices": vertices, "joints": joints}
    groups = body_part_vertices(body)
    out = {"preset": name, "fps": config.fps, "frames": config.frames,
           "seconds_of_motion": round(config.frames / config.fps, 3), "cameras": config.cameras,
           "resolution": config.resolution, "motions": list(config.motions),
           "group_vertices": {g: len(idx) for g, idx in groups.items()}, "detectors": {}}
    for detector in detectors:
        root = work / f"{name}_{detector}"
        shutil.copytree(prepared, root)
        gt_args = ("--gt", str(capture / "gt" / "markers3d.npz")) if detector == "gt" else ()
        _timed_dyna(seconds, f"markers_{detector}", "markers", str(root), "--detector", detector,
                    *gt_args, "--workers", str(workers))
        _timed_dyna(seconds, f"track_{detector}", "track", str(root), "--workers", str(workers))
        out["detectors"][detector] = step_errors(body, root, gt, groups)
        shutil.rmtree(root)
    out["stage_s"] = seconds
    out["tree"] = _tree_state()
    return out


def _tree_state() -> dict:
    """The commit and the uncommitted files of the tracker that a result was measured on."""
    def git(*args: str) -> str:
        done = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True)
        return done.stdout.strip()

    return {"commit": git("rev-parse", "--short", "HEAD"),
            "uncommitted_track_files": git("status", "--porcelain", "--", "dynahuman_tools/track").splitlines()}


def fast_table(entry: dict) -> str:
    """Markdown table of one fps: a row per detector and step, "median / p90" mm per group."""
    groups = list(entry["group_vertices"])
    head = ["detector", "step", "MPJPE", "all", *(g.replace("_", " ") for g in groups)]
    lines = [f"### {entry['preset']}: {entry['frames']} frames at {entry['fps']:g} fps "
             f"({entry['seconds_of_motion']:g} s), {entry['cameras']} cameras {entry['resolution']}²",
             "", "vertex correspondence error, median / p90 (mm); MPJPE (mm)", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for detector, steps in entry["detectors"].items():
        for step in ("step1", "step2", "step3"):
            v = steps[step]["vertex_mm"]
            cells = [f"{v[g]['median']} / {v[g]['p90']}" for g in ("all", *groups)]
            lines.append(f"| {detector} | {step} | {steps[step]['mpjpe_mm']} | " + " | ".join(cells) + " |")
    lines.append("")
    for detector, steps in entry["detectors"].items():
        g, goal = steps["frames_beyond_guard"], steps["goal_issue18"]
        lines.append(f"- {detector}: frames where step 3 is above max(1.25 × step 2, step 2 + 3 mm): "
                     f"marker residual {g['markers']}, point residual {g['points']}, "
                     f"GT vertex error {g['gt_vertex_error']} (of {g['of']}); goal (median ≤ "
                     f"{GOAL_MEDIAN_MM:g}, p90 ≤ {GOAL_P90_MM:g} mm per group): "
                     + ("met" if goal["met"] else f"not met on {', '.join(goal['failing'])}"))
    return "\n".join(lines) + "\n"


def _previous_results() -> dict:
    """The last run's results (kept for the sections this run skips), {} if none or unreadable."""
    try:
        return json.loads(RESULTS.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def _fps_list(text: str) -> list[int]:
    values = [int(v) for v in text.split(",") if v.strip()]
    unknown = sorted(set(values) - set(FAST_FPS))
    if unknown:
        raise SystemExit(f"--fast {text}: no fast preset at {unknown} fps; choose from {FAST_FPS}")
    return values


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300, help="frames of the long sequence")
    parser.add_argument("--skip-demo", action="store_true", help="skip the rendered demo capture")
    parser.add_argument("--skip-long", action="store_true", help="skip the long synthetic sequence")
    parser.add_argument("--noise", type=float, default=0.01, help="marker noise (m) on the demo")
    parser.add_argument("--workers", type=int, default=2, help="track worker processes (steps 2, 3)")
    parser.add_argument("--repeats", type=int, default=3, help="timed track runs per sequence")
    parser.add_argument("--preset", default="demo", help="synth preset of the rendered sequence")
    parser.add_argument("--fast", default=",".join(map(str, FAST_FPS)),
                        help="frame rates of the fast-motion captures (fast<fps> presets)")
    parser.add_argument("--skip-fast", action="store_true", help="skip the fast-motion captures")
    parser.add_argument("--detectors", default=",".join(DETECTORS),
                        help="marker detectors tracked on each fast capture")
    parser.add_argument("--cameras", type=int, help="cameras of the fast captures (default: the preset's)")
    parser.add_argument("--resolution", type=int, help="image size of the fast captures (default: the preset's)")
    args = parser.parse_args(argv)
    fast = [] if args.skip_fast else _fps_list(args.fast)
    results = {**_previous_results(),
               "notes": [f"track_s: {args.repeats} runs per sequence on fresh copies of its dataset",
                         "MPJPE, residuals, border ratio: quality of the last run (one value, not a timing)",
                         "fast: one run per fps; errors are quality figures, stage_s single wall times"],
               "cores": os.cpu_count(), "workers": args.workers,
               "torch_threads": "1 per process (dynahuman_tools.track.stage.single_threaded)",
               "load_average_at_start": round(os.getloadavg()[0], 2)}
    ran = [name for name, skip in (("long", args.skip_long), ("demo", args.skip_demo)) if not skip]
    with tempfile.TemporaryDirectory(prefix="bench_track_") as tmp:
        if "long" in ran:
            results["long"] = bench_long(args.frames, Path(tmp), args.workers, args.repeats)
        if "demo" in ran:
            results["demo"] = bench_demo(Path(tmp), args.noise, args.workers, args.repeats, args.preset)
        _save(results)
        detectors = [d.strip() for d in args.detectors.split(",") if d.strip()]
        for fps in fast:
            entry = bench_fast(fps, Path(tmp), detectors, args.workers, cameras=args.cameras,
                               resolution=args.resolution)
            results["fast"] = {**results.get("fast", {}), entry["preset"]: entry}
            print(fast_table(entry), flush=True)
            _save(results)  # each fps as it is done: a long run that stops keeps the others
    results["load_average_at_end"] = round(os.getloadavg()[0], 2)
    if ran:
        print(f"{'sequence':<8} {'frames':>6} {'s/frame':>8} {'MPJPE step1/2/3 (mm)':>24} {'border ratio':>13}")
    for name in ran:
        r = results[name]
        m = r["mpjpe_mm"]
        ratio = r.get("border", {}).get("ratio")
        print(f"{name:<8} {r['frames']:>6} {r['s_per_frame_median']:>8.3f} "
              f"{m['step1']:>8} /{m['step2']:>6} /{m['step3']:>6} {str(ratio):>13}")
    _save(results)
    return results


def _save(results: dict) -> None:
    from dynahuman_tools.io import write_json

    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    write_json(RESULTS, results)


if __name__ == "__main__":
    main()
