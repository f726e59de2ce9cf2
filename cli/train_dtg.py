"""`dyna train dtg`: train the Dynamic Texture Generator on texture videos."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console


def dtg(
    data: Annotated[list[Path], typer.Option("--data", help="Dataset (textures/ + track/body.npz) or "
                                             "`dyna synth` capture (gt/textures/); repeat for several.")],
    out: Annotated[Path, typer.Option(help="Run folder (resumed when it holds a checkpoint).")] = Path("runs/dtg"),
    backbone: Annotated[str, typer.Option(help="tiny (CPU, from scratch) | wan (Wan 2.1 + LoRA).")] = "tiny",
    pretrained: Annotated[Path | None, typer.Option(help="Local Wan2.1-T2V-1.3B diffusers folder (wan).")] = None,
    resolution: Annotated[int | None, typer.Option(help="Working texture size (tiny: 64, wan: 256).")] = None,
    window: Annotated[int, typer.Option(min=1, help="Frames per training window (wan: 4k+1).")] = 49,
    batch: Annotated[int, typer.Option(min=1)] = 4,
    steps: Annotated[int, typer.Option(min=1)] = 2000,
    lr: Annotated[float | None, typer.Option(help="AdamW learning rate (tiny 1e-3, wan 1e-4).")] = None,
    lora_rank: Annotated[int, typer.Option(help="LoRA rank (wan).")] = 32,
    objective: Annotated[str, typer.Option(help="flow | regression (the deterministic baseline).")] = "flow",
    shared_noise: Annotated[float, typer.Option(min=0, max=1, help="Noise variance shared by frames.")] = 0.3,
    max_minutes: Annotated[float | None, typer.Option(help="Stop (and checkpoint) after this long.")] = None,
    sample_every: Annotated[int, typer.Option(help="Write a generated|GT mp4 every N steps (0: never).")] = 500,
    device: Annotated[str, typer.Option(help="cpu | cuda")] = "cpu",
    seed: Annotated[int, typer.Option()] = 0,
) -> None:
    """Train a DTG (rectified flow in texture space) and write config, checkpoints, metrics.jsonl.

    Texture videos keep the capture's fixed lighting, so give it clips that turn the body
    through the orientations it will generate (e.g. a `turn` clip): trained on walking and
    squatting only, the tiny DTG under-predicted a jog's turning by 40 % (bench/bench_dtg.py).

    Example:  dyna train dtg --data out/demo --backbone tiny --window 16 --steps 3000 --out runs/dtg
    """
    from avatardyn_models.dtg.data import resolve_source
    from avatardyn_models.dtg.train import DTGConfig, train_dtg
    from dynahuman_tools.errors import DynaError

    for source in data:  # before train_dtg makes the run folder: bad --data leaves no trace
        resolve_source(source)
    cfg: dict = {}
    if resolution is not None:
        cfg["resolution"] = resolution
    if backbone == "wan":
        if pretrained is None:
            raise DynaError("--backbone wan needs --pretrained", path=None,
                            fix="pass a local Wan2.1-T2V-1.3B diffusers folder (never downloaded)")
        from avatardyn_models.dtg.backbones.wan import training_dtype

        cfg.update(pretrained=str(pretrained), lora_rank=lora_rank, dtype=training_dtype(device))
    config = DTGConfig(backbone=backbone, backbone_config=cfg, window=window, batch=batch, steps=steps,
                       lr=lr if lr is not None else (1e-3 if backbone == "tiny" else 1e-4),
                       objective=objective, shared_noise=shared_noise, max_minutes=max_minutes,
                       sample_every=sample_every, device=device, seed=seed)
    console = Console()
    result = train_dtg(data, out, config, log=lambda line: console.print(
        f"step {line['step']}  loss {line['loss']:.4f}  lr {line['lr']:.2e}  {line['seconds']:.0f} s"))
    console.print(f"DTG run: {result.step} steps in {result.seconds:.0f} s → {result.run}")


def register(app: typer.Typer) -> None:
    from cli.train import train_app

    train_app.command("dtg")(dtg)
