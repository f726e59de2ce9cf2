"""`dyna train`: the model-training sub-commands (`ggd`: the Generalized Gaussian Decoder)."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from cli.common import BODY_MODEL_PATH_HELP

train_app = typer.Typer(
    help="Train the models: ggd (texture → Gaussians decoder).",
    no_args_is_help=True,
)


def _floats(spec: str | None, count: int, what: str) -> list[float]:
    if spec is None:
        return [1.0] * count
    values = [float(v) for v in spec.split(",") if v.strip()]
    if len(values) != count or any(v < 0 for v in values):
        raise typer.BadParameter(f"{what} needs {count} non-negative numbers, got {spec!r}")
    return values


def _ints(spec: str) -> list[int]:
    try:
        return [int(v) for v in spec.split(",") if v.strip()]
    except ValueError:
        raise typer.BadParameter(f"expected comma-separated integers, got {spec!r}") from None


def ggd(
    data: Annotated[list[Path], typer.Option(
        "--data", help="Dataset folder; repeat for several datasets (mixed by --mix).")],
    textures: Annotated[list[Path] | None, typer.Option(
        help="Texture video folder per dataset (default <dataset>/textures; a `dyna synth` "
        "capture's gt/textures works too). Repeat in --data order.")] = None,
    mix: Annotated[str | None, typer.Option(
        help="Sampling weights of the datasets, e.g. 0.9,0.1 (default equal).")] = None,
    name: Annotated[str, typer.Option(help="Run name: the run lives in RUNS_DIR/NAME.")] = "ggd",
    runs_dir: Annotated[Path, typer.Option(help="Folder of training runs.")] = Path("runs"),
    steps: Annotated[int, typer.Option(min=1, help="Optimizer steps (one frame each).")] = 2000,
    lr: Annotated[float, typer.Option(min=0, help="AdamW learning rate.")] = 1e-4,
    resolution: Annotated[int, typer.Option(
        min=8, help="Decoder resolution R; must divide the texture resolution.")] = 256,
    base_channels: Annotated[int, typer.Option(min=8, help="UNet width of the first level.")] = 32,
    channel_mults: Annotated[str, typer.Option(help="UNet width multipliers per level.")] = "1,2,4,4",
    views: Annotated[int, typer.Option(min=1, help="Cameras rendered per step.")] = 2,
    val_cameras: Annotated[int, typer.Option(
        min=0, help="Evenly spaced cameras held out for validation.")] = 2,
    image_scale: Annotated[float, typer.Option(
        min=0.05, max=1.0, help="Resize images by this before cropping (speed).")] = 1.0,
    static_texture: Annotated[bool, typer.Option(
        "--static-texture", help="Train the static-texture baseline (identity texture + "
        "normal map as input).")] = False,
    body_source: Annotated[str, typer.Option(
        help="Posed body: auto (deform if present, else track) | track | deform | gt (a "
        "`dyna synth` capture's exact GT).")] = "auto",
    gt_path: Annotated[Path | None, typer.Option(
        help="The synthetic capture's gt/ folder for --body-source gt (default: the ingest "
        "source's gt/).")] = None,
    body_model_path: Annotated[Path | None, typer.Option(help=BODY_MODEL_PATH_HELP)] = None,
    vgg19_weights: Annotated[Path | None, typer.Option(
        help="Local torchvision VGG19 state dict for the ID-MRF loss (without it the term is "
        "off; nothing is downloaded).")] = None,
    weights: Annotated[Path | None, typer.Option(
        help="Start from this decoder checkpoint (same config).")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue the run from its latest "
                                         "checkpoint.")] = False,
    checkpoint_every: Annotated[int, typer.Option(min=1)] = 250,
    val_every: Annotated[int, typer.Option(min=1)] = 250,
    max_minutes: Annotated[float | None, typer.Option(
        min=0, help="Stop (with a checkpoint) after this much training time.")] = None,
    seed: Annotated[int, typer.Option(help="Seed of initialisation and sampling.")] = 0,
) -> None:
    """Train the Generalized Gaussian Decoder (texture + normal map → texel Gaussians).

    Example:  dyna train ggd --data data/s01 --data data/s02 --mix 0.9,0.1 --name ggd_v1 --steps 20000 --vgg19-weights ~/weights/vgg19.pth
    """
    from avatardyn_models.ggd.data import GGDSource
    from avatardyn_models.ggd.model import GGDConfig
    from avatardyn_models.ggd.train import TrainConfig, train_ggd

    textures = list(textures or [])
    if textures and len(textures) != len(data):
        raise typer.BadParameter(f"{len(textures)} --textures for {len(data)} --data folders")
    weights_mix = _floats(mix, len(data), "--mix")
    sources = [GGDSource.open(ds, textures=textures[i] if textures else None, body_source=body_source,
                              gt_path=gt_path, weight=weights_mix[i], body_model_path=body_model_path)
               for i, ds in enumerate(data)]
    model_config = GGDConfig(resolution=resolution, base_channels=base_channels,
                             channel_mults=_ints(channel_mults),
                             input="static" if static_texture else "dynamic")
    config = TrainConfig(name=name, runs_dir=str(runs_dir), steps=steps, lr=lr, views=views,
                         val_cameras=val_cameras, image_scale=image_scale,
                         vgg19_weights=None if vgg19_weights is None else str(vgg19_weights),
                         checkpoint_every=checkpoint_every, val_every=val_every,
                         max_seconds=None if max_minutes is None else max_minutes * 60.0, seed=seed)
    console = Console()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = train_ggd(sources, model_config, config, resume=resume, init_weights=weights)
    for w in caught:
        console.print(f"[yellow]warning:[/] {w.message}")
    if result.resumed_from is not None:
        console.print(f"resumed from step {result.resumed_from}")
    loss = "–" if result.last_loss is None else f"{result.last_loss:.4f}"
    console.print(f"train ggd: step {result.step} in {result.seconds:.0f} s, last loss {loss} → "
                  f"{result.run_dir}")
    if result.validation:
        v = result.validation
        console.print(f"  validation ({v['val_views']} held-out views): PSNR {v['val_psnr']:.2f} dB, "
                      f"SSIM {v['val_ssim']:.3f}")


def register(app: typer.Typer) -> None:
    train_app.command("ggd")(ggd)
    app.add_typer(train_app, name="train")
