"""Wan-1.3B LoRA training step of the DTG: time and peak GPU memory at 49×256².

    python bench/bench_wan.py [--pretrained DIR] [--repeats 5] [--frames 49] [--resolution 256]
    python bench/bench_wan.py --tiny     # the test-size configs on CPU: checks this script

The backbone is built as `dyna train dtg --backbone wan` builds it — `WanBackbone.
from_pretrained` (48-channel patch embedding, LoRA rank 32 on attention and FFN, gradient
checkpointing, bfloat16 on CUDA) — from DIR, or without DIR from a folder of randomly
initialised weights with Wan2.1-T2V-1.3B's architecture (`WAN_1_3B` and the default
`AutoencoderKLWan`): a step's time and memory do not depend on the weight values.

One step = `dtg.train.step_loss` on a random batch of one window (VAE encoding of the
texture video, identity and normal maps; 49×256² → latents 13×32×32), backward, AdamW
update of the trainable tensors. The parts are timed too: the VAE encodings alone and the
transformer forward + backward alone. Issue 8's estimate to beat: 0.2–0.5 s per step on
an H100. Without a CUDA device (and without --tiny) nothing is measured; the result says
so. Writes bench/results/wan.json.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import cuda_sync, repeat  # noqa: E402

RESULTS = Path(__file__).parent / "results" / "wan.json"


def build_backbone(pretrained: Path | None, workdir: Path, *, tiny: bool, resolution: int, device: str,
                   dtype: str = "auto"):
    """The `wan` backbone on `device` in `dtype` ("auto": as `dyna train dtg` picks for the
    device): from `pretrained`, else from random weights."""
    from avatardyn_models.dtg.backbones.wan import (
        TINY_TRANSFORMER,
        TINY_VAE,
        WAN_1_3B,
        WanBackbone,
        training_dtype,
        write_random_pretrained,
    )

    if pretrained is None:
        transformer, vae = (TINY_TRANSFORMER, TINY_VAE) if tiny else (WAN_1_3B, {})
        pretrained = write_random_pretrained(workdir / "wan_random", transformer, vae)
    dtype = training_dtype(device) if dtype == "auto" else dtype
    return WanBackbone.from_pretrained(pretrained, resolution=resolution, dtype=dtype).to(device)


def random_batch(frames: int, resolution: int, device: str):
    """One window of random textures/normals [1,T,3,R,R] (the step does not depend on content)."""
    from avatardyn_models.dtg.data import Batch

    g = torch.Generator().manual_seed(0)
    R = resolution
    return Batch(torch.rand(1, frames, 3, R, R, generator=g).to(device),
                 (2 * torch.rand(1, frames, 3, R, R, generator=g) - 1).to(device),
                 torch.rand(1, 3, R, R, generator=g).to(device),
                 (2 * torch.rand(1, 3, R, R, generator=g) - 1).to(device),
                 torch.ones(1, R, R, dtype=torch.bool, device=device),
                 torch.eye(3, device=device).expand(1, frames, 3, 3))


def measure(backbone, frames: int, resolution: int, repeats: int, device: str) -> dict:
    """Step, VAE-encode and transformer-only timings (+ peak memory on CUDA)."""
    from avatardyn_models.dtg.train import DTGConfig, step_loss

    batch = random_batch(frames, resolution, device)
    config = DTGConfig(backbone="wan", window=frames)
    params = [p for p in backbone.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=1e-4)
    generator = torch.Generator().manual_seed(0)
    sync = cuda_sync if device == "cuda" else (lambda fn: fn)

    def step():
        loss = step_loss(backbone, batch, config, generator)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        return loss

    @torch.no_grad()
    def encode():
        z0 = backbone.encode(batch.color, batch.identity)
        return z0, backbone.condition(batch.identity, batch.identity_normal, batch.normals)

    z0, cond = encode()
    sigma = torch.full((1,), 0.5, device=device)

    def transformer():
        v = backbone.velocity(z0 + 0.5 * torch.randn_like(z0), sigma, cond)
        v.square().mean().backward()

    if device == "cuda":
        torch.cuda.reset_peak_memory_stats()
    step_s, loss = repeat(sync(step), repeats, warmup=1)
    peak = torch.cuda.max_memory_allocated() / 2**30 if device == "cuda" else None
    out = {"device": torch.cuda.get_device_name(0) if device == "cuda" else "cpu",
           "frames": frames, "resolution": resolution, "latents": list(z0.shape[1:]),
           "trainable_params": sum(p.numel() for p in params),
           "params": sum(p.numel() for p in backbone.transformer.parameters()),
           "dtype": str(backbone.compute_dtype).removeprefix("torch."), "loss": float(loss.detach()),
           "step": step_s, "peak_memory_gib": peak,
           "vae_encode": repeat(sync(encode), repeats, warmup=1)[0],
           "transformer_fwd_bwd": repeat(sync(transformer), repeats, warmup=1)[0]}
    optimizer.zero_grad(set_to_none=True)
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pretrained", type=Path, default=None, help="local Wan2.1-T2V-1.3B diffusers folder")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--frames", type=int, default=49)
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--tiny", action="store_true", help="test-size configs on CPU (checks the script)")
    parser.add_argument("--dtype", choices=("auto", "float32", "bfloat16"), default="auto",
                        help="auto: as `dyna train dtg` picks (bfloat16 on CUDA, float32 on CPU)")
    args = parser.parse_args(argv)
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "2")))
    device = "cpu" if args.tiny else "cuda"
    frames, resolution = (5, 32) if args.tiny else (args.frames, args.resolution)
    result = {"notes": [f"median of {args.repeats} repeats after a warm-up each; weights "
                        f"{'from ' + str(args.pretrained) if args.pretrained else 'random (same architecture)'}"]}
    if device == "cuda" and not torch.cuda.is_available():
        result["skipped"] = "no CUDA device: the Wan-1.3B step was not measured"
        print(result["skipped"])
    else:
        with tempfile.TemporaryDirectory() as tmp:
            backbone = build_backbone(args.pretrained, Path(tmp), tiny=args.tiny, resolution=resolution,
                                      device=device, dtype=args.dtype)
            result.update(measure(backbone, frames, resolution, args.repeats, device))
        peak = result["peak_memory_gib"]
        print(f"wan step on {result['device']} ({frames}×{resolution}², latents {result['latents']}, "
              f"{result['trainable_params']:,} trainable of {result['params']:,}): median "
              f"{result['step']['median_s']:.3f} s (min {result['step']['min_s']:.3f}, max "
              f"{result['step']['max_s']:.3f}); VAE encode {result['vae_encode']['median_s']:.3f} s, transformer "
              f"fwd+bwd {result['transformer_fwd_bwd']['median_s']:.3f} s"
              + (f"; peak memory {peak:.1f} GiB" if peak is not None else ""))
    if not args.tiny:
        from dynahuman_tools.io import write_json

        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        write_json(RESULTS, result)
    return result


if __name__ == "__main__":
    main()
