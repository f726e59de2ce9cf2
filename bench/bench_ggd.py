"""Generalized Gaussian Decoder: dynamic-texture decoder vs the static-texture baseline.

Data: a `dyna synth --preset demo` capture (16 cameras, 384², 60 frames, 256² GT
textures), ingested; textures are the capture's exact GT (`gt/textures`, colour +
normals) and the body is the exact GT (`gt/body.npz` + `gt/cloth.npz`), so the numbers
judge the decoder, not the earlier stages. Kept in `--data` (made there once) or a temp
folder.

Step time: the run's training log holds the cumulative step time every 10 steps; each
10-step window gives a seconds-per-step value (the first step, with its warm-up, falls
outside them), reported as median, min and max over the windows.

Both models are trained with the same network, seed, learning rate and number of steps
(`--steps` each; other processes share the machine, so steps, not seconds, are what is
equal) on 12 cameras; 4 evenly spaced cameras are held out. "untrained" is the same
network at step 0: the input texture on Gaussians at their initial size. Quality: PSNR and
SSIM of the held-out views on every `--eval-step`-th frame, on the person's square crop
(background black in both; images resized by `--image-scale`). The paper's ablation on a
DynaHuman training subject: 32.02 vs 30.36 dB PSNR, 0.874 vs 0.808 SSIM (at 2K, full frames).

    PYTHONPATH=. python bench/bench_ggd.py [--data /tmp/ggdbench] [--steps 150] [--resolution 128]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _data import synth_capture  # noqa: E402
from _timing import stats  # noqa: E402

from avatardyn_models.ggd.baseline import static_config  # noqa: E402
from avatardyn_models.ggd.data import GGDData, GGDSource  # noqa: E402
from avatardyn_models.ggd.model import GGDConfig, GGDecoder  # noqa: E402
from avatardyn_models.ggd.texel_gaussians import TexelGaussians  # noqa: E402
from avatardyn_models.ggd.train import TrainConfig, evaluate, train_ggd  # noqa: E402
from dynahuman_tools.io import write_text  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
HELD_OUT = 4
LOG_EVERY = 10


def step_seconds(run_dir: Path) -> dict:
    """Seconds per step over each logged window of the run's `metrics.jsonl` (median, min, max)."""
    lines = (run_dir / "metrics.jsonl").read_text(encoding="utf-8").splitlines()
    train = [r for r in map(json.loads, filter(None, lines)) if r["kind"] == "train"]
    per_step = [(b["seconds"] - a["seconds"]) / (b["step"] - a["step"]) for a, b in zip(train, train[1:])]
    return stats(per_step)


def _capture(folder: Path) -> tuple[Path, Path]:
    """(capture, dataset) of the demo preset in `folder`, made once."""
    from dynahuman_tools.ingest import ingest
    from dynahuman_tools.synth import preset

    capture, dataset = folder / "capture", folder / "dataset"
    if not (capture / "synth.json").is_file():
        capture = synth_capture(preset("demo"), capture)
    if not (dataset / "dataset.json").is_file():
        ingest(capture, dataset, format="easymocap")
    return capture, dataset


def _train_and_eval(source: GGDSource, config: GGDConfig, args, runs: Path, name: str) -> dict:
    train = TrainConfig(name=name, runs_dir=str(runs), steps=args.steps, lr=args.lr, views=args.views,
                        val_cameras=HELD_OUT, image_scale=args.image_scale, val_frame_step=args.eval_step,
                        checkpoint_every=args.steps, val_every=args.steps, log_every=LOG_EVERY,
                        max_seconds=None if args.minutes is None else args.minutes * 60.0,
                        seed=args.seed, vgg19_weights=args.vgg19_weights)
    data = GGDData([source], resolution=config.resolution, kind=config.input, views=args.views,
                   val_cameras=HELD_OUT, image_scale=args.image_scale, val_frame_step=args.eval_step)
    texels = TexelGaussians.for_body(data.body, config.resolution)
    torch.manual_seed(args.seed)
    untrained = evaluate(GGDecoder(config), texels, data.validation())
    result = train_ggd([source], config, train, progress=not args.quiet)
    v = result.validation
    return {"steps": result.step, "step_s": step_seconds(result.run_dir),
            "psnr": round(v["val_psnr"], 3), "ssim": round(v["val_ssim"], 4),
            "eval_views": v["val_views"], "untrained_psnr": round(untrained["psnr"], 3),
            "untrained_ssim": round(untrained["ssim"], 4), "idmrf": result.idmrf_enabled}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, help="folder for the demo capture (made once)")
    parser.add_argument("--steps", type=int, default=150, help="training steps per model")
    parser.add_argument("--minutes", type=float, default=None, help="optional time cap per model")
    parser.add_argument("--resolution", type=int, default=128, help="decoder resolution R")
    parser.add_argument("--base-channels", type=int, default=16)
    parser.add_argument("--image-scale", type=float, default=0.5)
    parser.add_argument("--views", type=int, default=2)
    parser.add_argument("--lr", type=float, default=5e-4)
    parser.add_argument("--eval-step", type=int, default=5, help="evaluate every k-th frame")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--vgg19-weights", default=None)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--quiet", action="store_true")
    parser.add_argument("--out", type=Path, default=RESULTS / "ggd.json")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)

    with tempfile.TemporaryDirectory() as tmp:
        capture, dataset = _capture(args.data or Path(tmp) / "demo")
        source = GGDSource.open(dataset, textures=capture / "gt" / "textures", body_source="gt")
        config = GGDConfig(resolution=args.resolution, base_channels=args.base_channels,
                           channel_mults=[1, 2, 2, 4])
        runs = Path(tmp) / "runs"
        dynamic = _train_and_eval(source, config, args, runs, "dynamic")
        static = _train_and_eval(source, static_config(config), args, runs, "static")

    result = {
        "notes": [f"step_s: per-step time over the {LOG_EVERY}-step windows of each training run",
                  "PSNR/SSIM: quality of one training run per model (one value each)"],
        "data": "dyna synth --preset demo (16 cams, 384², 60 frames); GT textures (gt/textures) "
                "and GT body (gt/body.npz + gt/cloth.npz)",
        "protocol": f"{16 - HELD_OUT} training cameras, {HELD_OUT} held out; every "
                    f"{args.eval_step}th frame; person square crop, black background; images × "
                    f"{args.image_scale}",
        "decoder": {"resolution": args.resolution, "base_channels": args.base_channels,
                    "channel_mults": [1, 2, 2, 4], "parameters": sum(
                        p.numel() for p in GGDecoder(config).parameters())},
        "training": {"steps_per_model": args.steps, "minutes_cap": args.minutes, "lr": args.lr,
                     "views": args.views,
                     "loss": "L1 + 0.1 (1-SSIM) + 0.005 reg" + (" + 0.01 ID-MRF" if args.vgg19_weights else
                                                               " (ID-MRF off: no VGG19 weights)")},
        "dynamic_texture": dynamic,
        "static_texture_baseline": static,
        "psnr_gain_db": round(dynamic["psnr"] - static["psnr"], 3),
        "paper": {"dynamic": {"psnr": 32.02, "ssim": 0.874}, "static": {"psnr": 30.36, "ssim": 0.808}},
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
    }
    print(f"{'model':<24}{'steps':>7}{'s/step':>8}{'min':>7}{'max':>7}{'PSNR':>8}{'SSIM':>8}"
          f"{'PSNR@0':>8}{'SSIM@0':>8}")
    for label, r in (("dynamic texture", dynamic), ("static texture baseline", static)):
        t = r["step_s"]
        print(f"{label:<24}{r['steps']:>7}{t['median_s']:>8.3f}{t['min_s']:>7.3f}{t['max_s']:>7.3f}"
              f"{r['psnr']:>8.2f}{r['ssim']:>8.3f}{r['untrained_psnr']:>8.2f}{r['untrained_ssim']:>8.3f}")
    write_text(args.out, json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
