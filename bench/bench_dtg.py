"""DTG benchmark: tiny-backbone training step time, and quality on a held-out motion and subject.

    python bench/bench_dtg.py [--minutes 4] [--frames 60] [--repeats 5] [--skip-quality] [--workdir DIR]
    python bench/bench_dtg.py --ablation window [--minutes 3] [--workdir DIR] [--out FILE]

Step time: median, min, max of `--repeats` optimizer steps after one warm-up step of the
demo's tiny DTG (128², patch 4: the UNet at 32²), on CPU and, when a CUDA device is
present, on it (synchronized).

Quality: `dyna synth` captures (4 cameras at 128², GT textures 128²; the demo's 16
cameras only slow the synthesis, GT textures do not depend on them) of six training clips —
subject 0 in walk+reach, squat+wave, turn+jump, turn+wave, subject 2 in turn+reach,
subject 3 in walk+squat — and two evaluation clips of a motion no training clip contains
(jog+arm_raise): by training subject 0 (`held_out_motion`) and by subject 1, never seen
(`held_out_subject`). The turning clips matter: the GT textures carry the capture's fixed
lighting, so a texel's colour follows its *world* normal, and the jog turns 1.5 rad in 2 s;
trained on walk+reach and squat+wave only (≤ 0.9 rad of yaw) the model never saw most
texels facing the key light from the jog's angles and under-predicted the residual by 40 %
(region correlation 0.71, energy 0.62×). The tiny DTG (flow) and the regression
baseline (same net, no noise) train for the given minutes each on the GT texture videos;
both then generate the evaluation clips from their bare-body normal maps and root
rotations (tiny at `--resolution` (128²) with the UNet at 16², window 16, batch 2, AdamW
2e-3 after a 10-step warm-up; before the wrinkling cloth this ran at 32²).
Metrics (`avatardyn_models.metrics.dynamics`) compare against the GT at the working
resolution, over garment regions: the GT garment texels (mean cloth displacement of
`gt/cloth.npz` above half the 3 mm loose fit) split by body part (argmax of the texels'
LBS part weights), parts under 16 texels dropped. Reference rows: the static identity
texture (what a static-texture avatar shows in texture space), and the GT delayed by one
frame (what a correct but late prediction scores).
Writes bench/results/dtg.json (or `--out`).

`--ablation window` (the paper's "w/o TI", no temporal interaction) replaces the two
quality runs by two flow runs of the same network, minutes and frames per step: window 16
(batch 2) and window 1 (batch 32, every frame a clip of its own, so the UNet's temporal
convolutions see one frame and its temporal attention attends to itself only). The window-1
model generates the evaluation clips frame by frame (each frame on its own, with its own
noise), the window-16 one in overlapping windows as above. Per clip it reports the per-frame
metrics above (energy×, wrinkle×, sharp×, KID — on residual patches of frame pairs —, corr)
and the video ones: flicker×, and frame SWD and ST-SWD × 10³ (`metrics.swd`, 3-frame
windows) of the generated texture video to the GT texture video (clamped to [0, 1],
off-chart texels zeroed), as a markdown table (printed and in the JSON under
`ablation_window.table`); writes bench/results/dtg_window.json (or `--out`). Measured with

    OMP_NUM_THREADS=2 PYTHONPATH=. .venv/bin/python bench/bench_dtg.py --ablation window \\
        --minutes 3 --workdir /tmp/dtgwin --out /tmp/dtgwin.json

on 2 cores shared with other jobs (window 16: 73 steps, window 1: 43 in the same 3 min),
held-out motion: frame SWD 19.5 vs 20.9 and wrinkle× 0.183 vs 0.178 (per frame alike), but
flicker× 1.76 vs 3.38 and ST-SWD 309 vs 815 (held-out subject: 25.2 vs 25.1, 2.15 vs 3.85,
308 vs 782) — the paper's "w/o TI" pattern. At this budget both flicker more than the GT,
so the frozen static identity still scores a lower ST-SWD (171) than either.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import cuda_sync, repeat  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "dtg.json"
RESULTS_WINDOW = Path(__file__).parent / "results" / "dtg_window.json"
TRAIN_CLIPS = ((("walk", "reach"), 0), (("squat", "wave"), 0), (("turn", "jump"), 0), (("turn", "wave"), 0),
               (("turn", "reach"), 2), (("walk", "squat"), 3))  # (motions, subject)
EVAL_CLIPS = {"held_out_motion": (("jog", "arm_raise"), 0), "held_out_subject": (("jog", "arm_raise"), 1)}
WINDOW, BATCH = 16, 2  # the quality runs' training window (frames) and windows per step


def step_time(repeats: int, resolution: int = 128, patch: int = 4, window: int = 16, batch: int = 2,
              device: str = "cpu") -> dict:
    """Seconds per optimizer step of the tiny backbone (default widths) on random data on `device`."""
    from avatardyn_models.dtg.backbones import build_backbone
    from avatardyn_models.dtg.data import Batch
    from avatardyn_models.dtg.train import DTGConfig, step_loss

    b = build_backbone("tiny", {"resolution": resolution, "patch": patch}).to(device)
    opt = torch.optim.AdamW(b.parameters(), lr=1e-3)
    R = resolution
    data = Batch(torch.rand(batch, window, 3, R, R), torch.rand(batch, window, 3, R, R), torch.rand(batch, 3, R, R),
                 torch.rand(batch, 3, R, R), torch.ones(batch, R, R, dtype=torch.bool),
                 torch.eye(3).expand(batch, window, 3, 3))
    data = Batch(*(getattr(data, f).to(device) for f in Batch.__dataclass_fields__))
    gen, config = torch.Generator().manual_seed(0), DTGConfig()

    def step():
        loss = step_loss(b, data, config, gen)
        opt.zero_grad()
        loss.backward()
        opt.step()

    seconds, _ = repeat(cuda_sync(step) if device == "cuda" else step, repeats, warmup=1)
    return {"device": device, "resolution": R, "patch": patch, "window": window, "batch": batch,
            "params": sum(p.numel() for p in b.parameters()), **seconds}


def body_part_regions(body, resolution: int) -> torch.Tensor:
    """[r,r] long: 1 + argmax body-part group per texel (0 off-chart), at `resolution`."""
    from avatardyn_models.dtg.backbones.tiny import resize_texture
    from dynahuman_tools.body.texel_map import TexelMap
    from dynahuman_tools.synth.garments import part_weights

    tmap = TexelMap.for_body(body, 128)
    parts = torch.as_tensor(tmap.interpolate(part_weights(body.joint_names, body.lbs_weights.numpy())))
    soft = resize_texture(parts.permute(2, 0, 1)[None].float(), resolution)[0]
    valid = resize_texture(torch.as_tensor(tmap.valid).float()[None, None], resolution)[0, 0] > 0.99
    return torch.where(valid, soft.argmax(0) + 1, 0)


def garment_mask(capture: Path, body, resolution: int) -> torch.Tensor:
    """[r,r] bool: texels whose mean GT cloth displacement exceeds half the loose fit."""
    import numpy as np

    from avatardyn_models.dtg.backbones.tiny import resize_texture
    from dynahuman_tools.body.texel_map import TexelMap
    from dynahuman_tools.synth.dynamics import LOOSE_FIT

    with np.load(capture / "gt" / "cloth.npz", allow_pickle=False) as z:
        on = (np.linalg.norm(z["cloth"], axis=-1).mean(0) > 0.5 * LOOSE_FIT).astype(np.float32)
    texels = torch.as_tensor(TexelMap.for_body(body, 128).interpolate(on[:, None]))[..., 0]
    return resize_texture(texels[None, None].float(), resolution)[0, 0] > 0.5


def clip_capture(workdir: Path, motions: tuple[str, ...], subject: int, frames: int) -> Path:
    """A `dyna synth` capture of `subject` performing `motions` (cached in `workdir`)."""
    from dynahuman_tools.synth import preset, synthesize

    out = workdir / f"{'+'.join(motions)}_s{subject}_f{frames}"
    if not (out / "synth.json").is_file():
        synthesize(out, preset("demo", frames=frames, motions=motions, seed=0, subject_seed=subject, cameras=4,
                               resolution=128, texture_resolution=128, atlas_resolution=128))
    return out


def bench_clips(workdir: Path, frames: int) -> tuple[list[Path], dict[str, Path]]:
    """(training captures of TRAIN_CLIPS, {name: evaluation capture} of EVAL_CLIPS), cached."""
    train = [clip_capture(workdir, m, s, frames) for m, s in TRAIN_CLIPS]
    return train, {name: clip_capture(workdir, m, s, frames) for name, (m, s) in EVAL_CLIPS.items()}


def training_config(minutes: float, resolution: int, world_normals: bool, window: int = WINDOW,
                    batch: int = BATCH, objective: str = "flow"):
    """The bench's tiny-DTG `DTGConfig`: `minutes` of training of `batch` windows of `window` frames."""
    from avatardyn_models.dtg.train import DTGConfig

    # The UNet runs at 16² (patch = res / 16): 3× faster steps than at 32² on 2 cores. At
    # 128² a texel is ~1.5 cm, so the 3–8 cm folds of the synthetic cloth are 2–5 texels.
    backbone = {"resolution": resolution, "patch": max(resolution // 16, 1), "channels": [32, 64, 128],
                "world_normals": world_normals}
    return DTGConfig(objective=objective, backbone_config=backbone, window=window, batch=batch, steps=100000,
                     lr=2e-3, warmup=10, ema=0.99, sample_every=0, checkpoint_every=10**9, max_minutes=minutes,
                     sample_steps=20)


def train_summary(result) -> dict:
    """Steps, seconds and the mean loss of the last 20 steps of a `TrainResult`."""
    return {"steps": result.step, "seconds": result.seconds, "final_loss": statistics.mean(result.losses[-20:])}


def eval_regions(capture: Path, body, resolution: int) -> tuple[torch.Tensor, dict]:
    """([r,r] long garment ∩ body-part labels of `capture`, their count and texel counts)."""
    from avatardyn_models.metrics.dynamics import garment_regions

    regions = garment_regions(body_part_regions(body, resolution), garment_mask(capture, body, resolution))
    return regions, {"count": int(regions.max()), "texels": torch.bincount(regions.flatten())[1:].tolist()}


def clip_info() -> dict:
    """The training and evaluation clips (motions joined by "+", subject) for the result JSON."""
    return {"train_clips": [{"motions": "+".join(m), "subject": s} for m, s in TRAIN_CLIPS],
            "eval_clips": {name: {"motions": "+".join(m), "subject": s} for name, (m, s) in EVAL_CLIPS.items()}}


def quality(minutes: float, frames: int, workdir: Path, world_normals: bool = True,
            resolution: int = 128) -> dict:
    from avatardyn_models.dtg.data import load_sequence
    from avatardyn_models.dtg.train import load_run, train_dtg
    from avatardyn_models.metrics.dynamics import dynamics_report
    from dynahuman_tools.body import load_body_model

    body = load_body_model("anny")
    train, evals = bench_clips(workdir, frames)
    res, window = resolution, WINDOW
    runs = {}
    for objective in ("flow", "regression"):
        config = training_config(minutes, res, world_normals, objective=objective)
        runs[objective] = train_summary(train_dtg(train, workdir / objective, config, body=body, resume=False))
    models = {objective: load_run(workdir / objective) for objective in runs}
    metrics, regions_info = {}, {}
    for name, capture in evals.items():
        held = load_sequence(capture, body, res)
        regions, regions_info[name] = eval_regions(capture, body, res)
        videos = {objective: windowed_video(model, held, window, cfg.shared_noise, objective == "regression")
                  for objective, (model, cfg) in models.items()}
        metrics[name] = {row: dynamics_report(video, held.color, held.identity, regions)
                         for row, video in {**videos, **reference_videos(held)}.items()}
    return {"regions": regions_info, "train": runs, **clip_info(),
            "frames": frames, "resolution": res, "world_normals": world_normals, "metrics": metrics}


def windowed_video(model, held, window: int, shared_noise: float, regression: bool = False,
                   steps: int = 20) -> torch.Tensor:
    """[T,3,R,R] texture video of the held-out sequence `held`, denoised in sliding windows
    of `window` frames overlapping by 4 (`dtg.sample.generate`), one noise draw for the clip."""
    from avatardyn_models.dtg.sample import generate

    return generate(model, held.identity[None], held.identity_normal[None], held.normals[None], steps=steps,
                    root_rotation=held.root_rotation[None], window=window, overlap=min(4, window - 1),
                    shared_noise=shared_noise, regression=regression)[0]


def per_frame_video(model, held, shared_noise: float, steps: int = 20) -> torch.Tensor:
    """[T,3,R,R] texture video of `held` with every frame generated on its own (window 1,
    its own noise): the frames go through the sampler as a batch of T one-frame clips, so
    no frame sees another (the tiny UNet normalises per frame) and none shares noise."""
    from avatardyn_models.dtg.sample import generate

    T = len(held)
    video = generate(model, held.identity[None].expand(T, -1, -1, -1),
                     held.identity_normal[None].expand(T, -1, -1, -1), held.normals[:, None], steps=steps,
                     root_rotation=held.root_rotation[:, None], window=1, overlap=0, shared_noise=shared_noise)
    return video[:, 0]


def reference_videos(held) -> dict[str, torch.Tensor]:
    """Reference rows [T,3,R,R]: the static identity texture (a static-texture avatar) and
    the GT delayed by one frame (a correct but late prediction)."""
    return {"static_identity": held.identity[None].expand(len(held), -1, -1, -1),
            "gt_delayed_1": torch.cat([held.color[:1], held.color[:-1]])}


def video_distances(video: torch.Tensor, reference: torch.Tensor, valid: torch.Tensor) -> dict:
    """Frame SWD and ST-SWD × 10³ (`metrics.swd`, reference = GT) of texture video
    [T,3,R,R] to reference [T,3,R,R], both clamped to [0,1] with off-chart texels
    (valid [R,R] False) zeroed, so only the chart's texels differ."""
    from avatardyn_models.metrics.swd import swd, video_swd

    mask = valid.to(video.dtype)
    real, fake = (x.float().clamp(0, 1) * mask for x in (reference, video))
    frame, space_time = swd(real, fake), video_swd(real, fake)
    return {"swd": frame.mean, "st_swd": space_time.mean, "swd_levels": frame.levels,
            "st_swd_levels": space_time.levels}


def window_ablation(minutes: float, frames: int, workdir: Path, world_normals: bool = True,
                    resolution: int = 128) -> dict:
    """The paper's "w/o TI" ablation: the flow DTG trained with window WINDOW and with
    window 1 (module docstring), per-frame and video metrics on the evaluation clips."""
    from avatardyn_models.dtg.data import load_sequence
    from avatardyn_models.dtg.train import load_run, train_dtg
    from avatardyn_models.metrics.dynamics import dynamics_report
    from dynahuman_tools.body import load_body_model

    body = load_body_model("anny")
    train, evals = bench_clips(workdir, frames)
    runs = {}
    for window in (WINDOW, 1):
        # The same frames per step (BATCH·WINDOW) and the same minutes for both windows.
        config = training_config(minutes, resolution, world_normals, window, batch=BATCH * WINDOW // window)
        result = train_dtg(train, workdir / f"window_{window}", config, body=body, resume=False)
        runs[f"window_{window}"] = {"window": window, "batch": config.batch, **train_summary(result)}
    models = {name: load_run(workdir / name) for name in runs}
    metrics, regions_info = {}, {}
    for clip, capture in evals.items():
        held = load_sequence(capture, body, resolution)
        regions, regions_info[clip] = eval_regions(capture, body, resolution)
        videos = {name: per_frame_video(model, held, cfg.shared_noise, cfg.sample_steps) if cfg.window == 1
                  else windowed_video(model, held, cfg.window, cfg.shared_noise, steps=cfg.sample_steps)
                  for name, (model, cfg) in models.items()}
        metrics[clip] = {row: {**dynamics_report(video, held.color, held.identity, regions),
                               **video_distances(video, held.color, held.valid)}
                         for row, video in {**videos, **reference_videos(held)}.items()}
    return {"regions": regions_info, "train": runs, **clip_info(), "frames": frames, "resolution": resolution,
            "world_normals": world_normals, "metrics": metrics, "table": window_table(metrics)}


WINDOW_COLUMNS = (("energy×", "energy_ratio", ".2f"), ("wrinkle×", "wrinkle_energy_ratio", ".3f"),
                  ("sharp×", "sharpness_ratio", ".3f"), ("KID", "kid", ".4f"), ("corr", "region_correlation", ".2f"),
                  ("flicker×", "flicker_ratio", ".2f"), ("SWD", "swd", ".1f"), ("ST-SWD", "st_swd", ".1f"))


def window_table(metrics: dict) -> str:
    """Markdown table of the window ablation: one row per clip and model (WINDOW_COLUMNS)."""
    lines = ["| clip | model | " + " | ".join(title for title, _, _ in WINDOW_COLUMNS) + " |",
             "|---|---|" + "---:|" * len(WINDOW_COLUMNS)]
    for clip, rows in metrics.items():
        for name, m in rows.items():
            lines.append(f"| {clip} | {name} | " + " | ".join(f"{m[key]:{fmt}}" for _, key, fmt in WINDOW_COLUMNS)
                         + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=4.0, help="training minutes per model")
    parser.add_argument("--frames", type=int, default=60, help="frames per synthesized clip")
    parser.add_argument("--repeats", type=int, default=5, help="timed optimizer steps")
    parser.add_argument("--workdir", type=Path, default=None,
                        help="keeps the synthesized captures between runs (default: a temp folder)")
    parser.add_argument("--skip-quality", action="store_true", help="time the step only")
    parser.add_argument("--out", type=Path, default=None,
                        help=f"result JSON (default {RESULTS}, with --ablation window {RESULTS_WINDOW})")
    parser.add_argument("--resolution", type=int, default=128,
                        help="working resolution of the quality runs (the UNet runs at 16²)")
    parser.add_argument("--no-world-normals", action="store_true",
                        help="ablation: condition on root-normalized normals only")
    parser.add_argument("--ablation", choices=["window"], default=None,
                        help=f"window: train the flow DTG with window {WINDOW} and with window 1 instead of "
                             "the flow/regression quality runs")
    args = parser.parse_args(argv)
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "2")))
    result = {"notes": [f"step_time: {args.repeats} optimizer steps after a warm-up step",
                        "quality: one time-budgeted training run per objective; its steps/seconds "
                        "and metrics are that run's (quality figures, not repeated timings)"],
              "cores": os.cpu_count(), "torch_threads": torch.get_num_threads(),
              "load_average": os.getloadavg()[0], "step_time": step_time(args.repeats)}
    if torch.cuda.is_available():
        result["step_time_cuda"] = step_time(args.repeats, device="cuda")
    for st in (result["step_time"], result.get("step_time_cuda")):
        if st is not None:
            print(f"tiny step on {st['device']} ({st['resolution']}² patch {st['patch']}, {st['window']} "
                  f"frames × batch {st['batch']}, {st['params']} params): median {st['median_s']:.3f} s "
                  f"(min {st['min_s']:.3f}, max {st['max_s']:.3f})")
    if args.ablation == "window":
        with tempfile.TemporaryDirectory() as tmp:
            result["ablation_window"] = window_ablation(args.minutes, args.frames, args.workdir or Path(tmp),
                                                        world_normals=not args.no_world_normals,
                                                        resolution=args.resolution)
        for name, run in result["ablation_window"]["train"].items():
            print(f"{name}: batch {run['batch']}, {run['steps']} steps in {run['seconds']:.0f} s, "
                  f"final loss {run['final_loss']:.4f}")
        print(result["ablation_window"]["table"])
    elif not args.skip_quality:
        with tempfile.TemporaryDirectory() as tmp:
            result["quality"] = quality(args.minutes, args.frames, args.workdir or Path(tmp),
                                        world_normals=not args.no_world_normals,
                                        resolution=args.resolution)
        print(f"{'clip':17s} {'model':16s} {'energy×':>8s} {'flicker×':>8s} {'corr':>6s} {'KID':>8s} "
              f"{'wrinkle×':>8s} {'sharp×':>8s}")
        for clip, rows in result["quality"]["metrics"].items():
            for name, m in rows.items():
                print(f"{clip:17s} {name:16s} {m['energy_ratio']:8.2f} {m['flicker_ratio']:8.2f} "
                      f"{m['region_correlation']:6.2f} {m['kid']:8.4f} "
                      f"{m['wrinkle_energy_ratio']:8.3f} {m['sharpness_ratio']:8.3f}")
    from dynahuman_tools.io import write_json

    write_json(args.out or (RESULTS_WINDOW if args.ablation == "window" else RESULTS), result)
    return result


if __name__ == "__main__":
    main()
