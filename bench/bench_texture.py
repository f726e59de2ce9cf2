"""Texture embedding: quality vs ground truth, speed per frame, solver vs Adam, EXR sizes,
`TextureVideo` read throughput.

Data: a `dyna synth --preset demo` capture (16 cameras, 384², 60 frames, 256² GT
textures), ingested; the body is the exact GT (`--body-source gt`), so the numbers judge
the embedding, not the tracking. Kept in `--data` (made there once) or a temp folder.

- quality: on `--eval-frames` evenly spaced frames, embedded from the 12 cameras left
  after holding out 4 (evenly spread): PSNR of the texture vs the GT texture (sRGB) over
  observed texels and over texels with ≥ 1 pixel's worth of sample weight; PSNR of the
  re-rendered textured mesh vs the held-out photos (person pixels). Also vs GT with all
  16 views. The GT texture and metric are unchanged (GT = the 1024² albedo atlas box-
  filtered to each 256² texel, × that frame's shading). For context the bench also
  reports the GT texture's own held-out re-render PSNR (the photos point-sample the
  4× finer atlas, so no 256² bilinear texture reproduces them much better), the splat
  alone, and the plain damped fit (μ = 0, λ = 0.15, the earlier default), which
  converges towards the bilinear L2 projection that over-shoots at sub-texel edges.
- speed: one frame with 16 views at 384² → 256², computed `--repeats` times per eval
  frame: posing, rasterization, weights, samples, normal equations, CG, fill, normal map
  (images already decoded); separately image decoding and the EXR write. Other
  processes share this machine, so medians (and min/max) are reported.
- solver vs baseline: Adam on `grid_sample` (same objective, same splat start) until it
  reaches the CG texture's PSNR vs GT; ratio of their times (samples shared, not timed).
- EXR: bytes per frame ZIP vs DWAB (and DWAB's colour error); TextureVideo frames/s
  reading [6, 256, 256] frames sequentially, with and without prefetching.

    PYTHONPATH=. python bench/bench_texture.py [--data /tmp/texbench] [--eval-frames 6] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _data import synth_capture  # noqa: E402
from _timing import repeat  # noqa: E402

from dynahuman_tools.body.texel_map import TexelMap  # noqa: E402
from dynahuman_tools.dataset import Dataset  # noqa: E402
from dynahuman_tools.io import write_text  # noqa: E402
from dynahuman_tools.texture.baseline import adam_texture  # noqa: E402
from dynahuman_tools.texture.color import linear_to_srgb  # noqa: E402
from dynahuman_tools.texture.embed import SolveConfig, _all_samples, embed_body_frame  # noqa: E402
from dynahuman_tools.texture.exr import read_exr, write_exr  # noqa: E402
from dynahuman_tools.texture.fill import fill_unobserved  # noqa: E402
from dynahuman_tools.texture.posed import posed_vertices  # noqa: E402
from dynahuman_tools.texture.rerender import render_texture  # noqa: E402
from dynahuman_tools.texture.solve import normal_equations, sample_texture, solve_texture  # noqa: E402
from dynahuman_tools.texture.stage import EmbedConfig, run_embed_textures  # noqa: E402
from dynahuman_tools.texture.video import TextureVideo  # noqa: E402
from dynahuman_tools.texture.views import corner_texel_coords, select_views  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
PLAIN_FIT_DAMPING = 0.15  # the earlier default: μ = 0, fixed λ (reported for comparison)
R = 256
HELD_OUT = 4


def _stats(values) -> dict:
    v = [float(x) for x in values]
    return {"median": float(np.median(v)), "min": min(v), "max": max(v), "n": len(v)}


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    return float(-10 * np.log10(max(float(np.mean((a - b) ** 2)), 1e-12)))


def prepare(data: Path, atlas: int | None = None) -> tuple[Dataset, Path]:
    """The demo capture (albedo atlas `atlas`², default the preset's) and its dataset
    under `data` (made once)."""
    from dynahuman_tools.ingest import ingest
    from dynahuman_tools.synth import preset

    fallback, root = data / "capture", data / "dataset"
    # A capture already in --data is used as it is (whatever made it).
    capture = fallback if (fallback / "synth.json").is_file() else synth_capture(
        preset("demo", atlas_resolution=atlas), fallback)
    if not (root / "dataset.json").is_file():
        ingest(capture, root, format="easymocap", progress=False)
    return Dataset.open(root), capture


class Frame:
    """Everything one frame's measurements need, decoded once."""

    def __init__(self, ds: Dataset, capture: Path, frame: int):
        self.frame = frame
        self.posed = posed_vertices(ds, frame, source="gt")
        body = self.posed.body
        self.tmap = TexelMap.for_body(body, R)
        self.corner_xy = corner_texel_coords(body.uv.numpy(), body.face_uv.numpy(), R)
        self.faces = body.faces.numpy()
        self.names = ds.camera_names
        self.cameras = [ds.cameras[n] for n in self.names]
        t0 = time.perf_counter()
        self.images = [ds.read_image(n, frame) for n in self.names]
        self.masks = [ds.read_mask(n, frame) for n in self.names]
        self.decode_s = time.perf_counter() - t0
        self.gt = read_exr(capture / "gt" / "textures" / f"{frame:06d}.exr", ("color",))["color"]

    def subset(self, views: list[int]):
        return ([self.cameras[k] for k in views], [self.images[k] for k in views],
                [self.masks[k] for k in views])

    def texture_psnr(self, color: np.ndarray, weight: np.ndarray) -> dict:
        valid = self.tmap.valid
        observed, full = valid & (weight > 0), valid & (weight >= 1)
        return {"observed": psnr(color[observed], self.gt[observed]),
                "full_pixel": psnr(color[full], self.gt[full]),
                "all_valid": psnr(color[valid], self.gt[valid]),
                "observed_fraction": float(observed.sum() / valid.sum()),
                "full_pixel_fraction": float(full.sum() / valid.sum())}

    def heldout_psnr(self, color: np.ndarray, views: list[int]) -> float:
        cams, images, masks = self.subset(views)
        rendered, covered = render_texture(color, self.posed.vertices, self.faces, self.corner_xy, cams)
        person = covered & np.stack(masks)
        photos = np.stack(images).astype(np.float32) / 255.0
        return psnr(rendered[person], photos[person])


def measure_quality(frames: list[Frame], config: SolveConfig) -> dict:
    split = select_views(frames[0].cameras, len(frames[0].cameras) - HELD_OUT)
    held = [k for k in range(len(frames[0].cameras)) if k not in split]
    splat_config = replace(config, iterations=0)
    rows = []
    for f in frames:
        out = embed_body_frame(f.posed, f.tmap, f.corner_xy, *f.subset(split), config)
        splat = embed_body_frame(f.posed, f.tmap, f.corner_xy, *f.subset(split), splat_config)
        fit = embed_body_frame(f.posed, f.tmap, f.corner_xy, *f.subset(split),
                               replace(config, prior=0.0, damping=PLAIN_FIT_DAMPING))
        all_views = embed_body_frame(f.posed, f.tmap, f.corner_xy, f.cameras, f.images, f.masks, config)
        splat_q = f.texture_psnr(splat.color, splat.weight)
        fit_q = f.texture_psnr(fit.color, fit.weight)
        rows.append({"frame": f.frame, **f.texture_psnr(out.color, out.weight),
                     "heldout_render": f.heldout_psnr(out.color, held),
                     "gt_heldout_render": f.heldout_psnr(f.gt, held),
                     "splat_observed": splat_q["observed"], "splat_full_pixel": splat_q["full_pixel"],
                     "splat_heldout_render": f.heldout_psnr(splat.color, held),
                     "plain_fit_observed": fit_q["observed"], "plain_fit_full_pixel": fit_q["full_pixel"],
                     "plain_fit_heldout_render": f.heldout_psnr(fit.color, held),
                     "all16_observed": f.texture_psnr(all_views.color, all_views.weight)["observed"],
                     "all16_full_pixel": f.texture_psnr(all_views.color, all_views.weight)["full_pixel"]})
    keys = [k for k in rows[0] if k != "frame"]
    return {"embed_cameras": [frames[0].names[k] for k in split],
            "heldout_cameras": [frames[0].names[k] for k in held],
            "mean": {k: float(np.mean([r[k] for r in rows])) for k in keys}, "frames": rows}


def measure_speed(frames: list[Frame], config: SolveConfig, repeats: int, ds: Dataset) -> dict:
    total, cpu, parts = [], [], {}
    for f in frames:
        for _ in range(repeats):
            c0 = time.process_time()
            t0 = time.perf_counter()
            posed = posed_vertices(ds, f.frame, source="gt")
            pose_s = time.perf_counter() - t0
            out = embed_body_frame(posed, f.tmap, f.corner_xy, f.cameras, f.images, f.masks, config)
            total.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            for k, v in {"pose": pose_s, **out.seconds}.items():
                parts.setdefault(k, []).append(v)
    with tempfile.TemporaryDirectory() as tmp:
        write_s = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            write_exr(Path(tmp) / "f.exr", {"color": out.color, "normal": out.normal,
                                            "weight": (out.weight[..., None], "Y")})
            write_s.append(time.perf_counter() - t0)
    return {"compute_s": _stats(total), "compute_cpu_s": _stats(cpu), "parts_s": {k: _stats(v) for k, v in parts.items()},
            "decode_16_images_and_masks_s": _stats([f.decode_s for f in frames]),
            "exr_write_s": _stats(write_s)}


def measure_baseline(frames: list[Frame], config: SolveConfig, max_iterations: int) -> dict:
    rows = [_baseline_frame(f, config, max_iterations) for f in frames]
    return {"median_speed_ratio": float(np.median([r["speed_ratio"] for r in rows])), "frames": rows}


def _baseline_frame(f: Frame, config: SolveConfig, max_iterations: int) -> dict:
    """CG vs Adam on one frame: time for Adam to reach the CG texture's objective value
    (equal solution quality; PSNR vs GT is reported for both)."""
    samples, _ = _all_samples(f.posed.vertices, f.faces, f.corner_xy, f.cameras, f.images,
                              f.masks, config.weights)
    valid = f.tmap.valid
    t0 = time.perf_counter()
    eq = normal_equations(samples, R)
    ours = solve_texture(eq, prior=config.prior, damping=config.damping,
                         iterations=config.iterations)
    ours_s = time.perf_counter() - t0
    splat = eq.splat()
    observed = valid & (eq.weight > 0)

    def objective(linear: np.ndarray) -> float:
        r = sample_texture(linear, samples.x, samples.y) - samples.color
        pull = config.prior * eq.weight + config.damping
        return float((samples.weight[:, None] * r**2).sum() + (pull[..., None] * (linear - splat) ** 2).sum())

    def quality(linear: np.ndarray) -> float:
        color = linear_to_srgb(fill_unobserved(np.clip(linear, 0, 1), eq.weight > 0, valid))
        return psnr(color[observed], f.gt[observed])

    target = objective(ours)
    reached = {"iterations": None, "objective": None, "check_s": 0.0, "texture": None}

    def stop(step: int, texture: np.ndarray) -> bool:
        t = time.perf_counter()
        value = objective(texture)
        reached["check_s"] += time.perf_counter() - t  # the check is not the baseline's cost
        reached.update(iterations=step, objective=value, texture=texture)
        return value <= target

    t0 = time.perf_counter()
    adam_texture(samples, R, splat, prior=config.prior, damping=config.damping,
                 iterations=max_iterations,
                 callback=stop)
    adam_s = time.perf_counter() - t0 - reached["check_s"]
    return {"frame": f.frame, "ours_s": ours_s, "ours_objective": target,
            "ours_psnr_vs_gt": quality(ours), "splat_objective": objective(splat),
            "adam_s": adam_s, "adam_iterations": reached["iterations"],
            "adam_objective": reached["objective"], "adam_psnr_vs_gt": quality(reached["texture"]),
            "adam_reached": bool(reached["objective"] <= target), "speed_ratio": adam_s / ours_s}


def measure_files(capture: Path, count: int, repeats: int, config: SolveConfig) -> dict:
    """A fresh dataset of the first `count` frames, embedded by the stage (16 views)."""
    from dynahuman_tools.ingest import ingest

    work = tempfile.TemporaryDirectory(prefix="bench-texture-stage-")
    root = Path(work.name) / "dataset"
    embed = EmbedConfig(resolution=R, views=16, body_source="gt", solve=config)
    fresh = {}

    def fresh_dataset():
        shutil.rmtree(root, ignore_errors=True)
        fresh["ds"] = ingest(capture, root, format="easymocap", frames=f"0:{count}", progress=False)

    stage_s, result = repeat(lambda: run_embed_textures(fresh["ds"], embed, frames=fresh["ds"].frames,
                                                        progress=False), repeats, setup=fresh_dataset)
    ds, frames = fresh["ds"], fresh["ds"].frames
    folder = result.folder
    sizes = [(folder / f"{f:06d}.exr").stat().st_size for f in result.frames]
    layers = read_exr(folder / f"{result.frames[0]:06d}.exr")
    layers["weight"] = (layers["weight"], "Y")
    with tempfile.TemporaryDirectory() as tmp:
        lossy = Path(tmp) / "dwab.exr"
        write_exr(lossy, layers, compression="dwab")
        back = read_exr(lossy)
        dwab_bytes = lossy.stat().st_size
        color_only = Path(tmp) / "color.exr"
        write_exr(color_only, {"color": layers["color"]})
        color_zip = color_only.stat().st_size
    valid = result.folder.joinpath("valid.png")
    mask = TexelMap.for_body(posed_vertices(ds, frames[0], source="gt").body, R).valid
    rates = {}
    for prefetch in (0, 4):
        runs = []
        for _ in range(repeats):
            with TextureVideo(folder, prefetch=prefetch) as video:
                t0 = time.perf_counter()
                for start in range(0, len(video) - 7, 8):
                    video.window(start, 8)
                runs.append((len(video) // 8 * 8) / (time.perf_counter() - t0))
        rates[f"prefetch_{prefetch}"] = _stats(runs)
    out = {
        "stage_frames": len(result.frames), "stage_s": stage_s,
        "stage_s_per_frame_median": stage_s["median_s"] / len(result.frames),
        "zip_bytes_per_frame": _stats(sizes), "zip_color_only_bytes": color_zip,
        "dwab_bytes_per_frame": dwab_bytes,
        "dwab_color_max_abs_error": float(np.abs(back["color"] - layers["color"])[mask].max()),
        "dwab_weight_max_rel_error": float((np.abs(back["weight"] - layers["weight"][0])
                                            / np.maximum(layers["weight"][0], 1e-3))[mask].max()),
        "dwab_color_psnr_vs_zip": psnr(back["color"][mask], layers["color"][mask]),
        "dwab_normal_max_abs_error": float(np.abs(back["normal"] - layers["normal"])[mask].max()),
        "valid_png_bytes": valid.stat().st_size,
        "video_read_frames_per_s": rates,
    }
    work.cleanup()
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=None, help="Folder keeping the capture + dataset.")
    parser.add_argument("--atlas", type=int, default=None,
                        help="Albedo atlas of the synthetic images (default: the demo's 1024²; "
                        "256 makes the GT texture exactly what a 256² texture can render).")
    parser.add_argument("--out", type=Path, default=RESULTS / "texture.json")
    parser.add_argument("--eval-frames", type=int, default=6)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--stage-frames", type=int, default=24)
    parser.add_argument("--damping", type=float, default=SolveConfig().damping)
    parser.add_argument("--iterations", type=int, default=SolveConfig().iterations)
    parser.add_argument("--prior", type=float, default=SolveConfig().prior,
                        help="μ: pull toward the splat relative to each texel's sample weight.")
    parser.add_argument("--adam-iterations", type=int, default=300)
    args = parser.parse_args(argv)
    torch.set_num_threads(min(2, os.cpu_count() or 1))
    tmp = None
    if args.data is None:
        tmp = tempfile.TemporaryDirectory(prefix="bench-texture-")
        args.data = Path(tmp.name)
    ds, capture = prepare(args.data, args.atlas)
    all_frames = ds.frames
    picks = np.linspace(0, len(all_frames) - 1, args.eval_frames + 2).round().astype(int)[1:-1]
    frames = [Frame(ds, capture, all_frames[k]) for k in picks]
    config = SolveConfig(damping=args.damping, iterations=args.iterations, prior=args.prior)
    embed_body_frame(frames[0].posed, frames[0].tmap, frames[0].corner_xy, frames[0].cameras,
                     frames[0].images, frames[0].masks, config)  # JIT warm-up
    out = {
        "cores": os.cpu_count(), "torch_threads": torch.get_num_threads(),
        "note": "machine shared with other processes: medians of repeats",
        "notes": ["speed, EXR write, stage, TextureVideo read: medians of --repeats runs (per eval frame)",
                  "solver_vs_adam: one timed solve per frame, median ratio over 3 frames",
                  "PSNR figures: quality (deterministic, one value each)"],
        "data": f"dyna synth --preset demo (16 cams, 384², {args.atlas or 1024}² albedo atlas, "
                "JPEG q95) → ingest (JPEG q95 again); body = GT",
        "config": {"resolution": R, "prior": args.prior, "damping": args.damping,
                   "iterations": args.iterations,
                   "weights": vars(config.weights)},
        "load_average_at_start": os.getloadavg()[0],
        "eval_frames": [f.frame for f in frames],
        "quality": measure_quality(frames, config),
        "speed_16_views": measure_speed(frames, config, args.repeats, ds),
        "solver_vs_adam": measure_baseline(frames[:3], config, args.adam_iterations),
        "files": measure_files(capture, args.stage_frames, args.repeats, config),
    }
    _print(out)
    write_text(args.out, json.dumps(out, indent=2) + "\n")
    if tmp is not None:
        tmp.cleanup()
    return out


def _print(out: dict) -> None:
    q, s, b, f = out["quality"]["mean"], out["speed_16_views"], out["solver_vs_adam"], out["files"]
    print(f"texture embedding, {out['cores']} cores, {out['torch_threads']} torch threads "
          f"({out['note']})")
    print(f"  PSNR vs GT (12 views): observed {q['observed']:.2f} dB, ≥1 px weight "
          f"{q['full_pixel']:.2f} dB, all valid {q['all_valid']:.2f} dB; 16 views: observed "
          f"{q['all16_observed']:.2f}, ≥1 px {q['all16_full_pixel']:.2f}")
    print(f"  held-out camera re-render PSNR: {q['heldout_render']:.2f} dB (the GT texture itself: "
          f"{q['gt_heldout_render']:.2f} dB: the photos are point samples of a finer atlas)")
    print(f"  for comparison: splat alone observed {q['splat_observed']:.2f}, ≥1 px "
          f"{q['splat_full_pixel']:.2f}, held-out {q['splat_heldout_render']:.2f}; plain damped fit "
          f"(μ=0, λ={PLAIN_FIT_DAMPING}) observed {q['plain_fit_observed']:.2f}, ≥1 px "
          f"{q['plain_fit_full_pixel']:.2f}, held-out {q['plain_fit_heldout_render']:.2f}")
    c = s["compute_s"]
    print(f"  per frame (16 views 384² → 256²): {c['median'] * 1e3:.1f} ms median "
          f"[{c['min'] * 1e3:.1f}, {c['max'] * 1e3:.1f}]; decode {s['decode_16_images_and_masks_s']['median'] * 1e3:.1f} ms, "
          f"EXR write {s['exr_write_s']['median'] * 1e3:.1f} ms; CPU time {s['compute_cpu_s']['median'] * 1e3:.1f} ms")
    print("    " + ", ".join(f"{k} {v['median'] * 1e3:.1f}" for k, v in s["parts_s"].items()) + " (ms)")
    print(f"  CG vs Adam(grid_sample) at equal objective: {b['median_speed_ratio']:.1f}× faster "
          f"(Adam iterations: {[r['adam_iterations'] for r in b['frames']]})")
    print(f"  EXR/frame: ZIP {f['zip_bytes_per_frame']['median'] / 1e3:.0f} KB (7 ch), DWAB "
          f"{f['dwab_bytes_per_frame'] / 1e3:.0f} KB (colour PSNR vs ZIP {f['dwab_color_psnr_vs_zip']:.1f} dB); "
          f"stage {f['stage_s_per_frame_median'] * 1e3:.0f} ms/frame")
    r = f["video_read_frames_per_s"]
    print(f"  TextureVideo read: {r['prefetch_0']['median']:.0f} frames/s, prefetch 4: "
          f"{r['prefetch_4']['median']:.0f} frames/s")


if __name__ == "__main__":
    main()
