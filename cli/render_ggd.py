"""`dyna render-ggd`: render a trained decoder to images/mp4 and export per-frame .ply."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from cli.common import BODY_MODEL_PATH_HELP, parse_frames


def render_ggd(
    run: Annotated[Path, typer.Argument(help="Run folder of `dyna train ggd` (runs/NAME) or a "
                                        "checkpoint folder.")],
    dataset: Annotated[Path, typer.Argument(help="Dataset whose textures and bodies to decode.")],
    out: Annotated[Path | None, typer.Option(help="Output folder (default RUN/render).")] = None,
    frames: Annotated[str | None, typer.Option(help="Frames, e.g. 0:60:5 or 3,7,9 (default all).")] = None,
    cameras: Annotated[str | None, typer.Option(help="Cameras, e.g. cam00,cam04 (default all).")] = None,
    textures: Annotated[Path | None, typer.Option(
        help="Texture video folder (default DATASET/textures).")] = None,
    body_source: Annotated[str, typer.Option(help="auto | track | deform | gt.")] = "auto",
    gt_path: Annotated[Path | None, typer.Option(help="gt/ folder for --body-source gt.")] = None,
    body_model_path: Annotated[Path | None, typer.Option(help=BODY_MODEL_PATH_HELP)] = None,
    scale: Annotated[float, typer.Option(min=0.05, max=4.0, help="Image size factor.")] = 1.0,
    white: Annotated[bool, typer.Option("--white", help="White background (default black).")] = False,
    video: Annotated[bool, typer.Option(help="Also write <camera>.mp4.")] = True,
    ply: Annotated[bool, typer.Option(help="Also write ply/%06d.ply (INRIA 3DGS layout).")] = True,
) -> None:
    """Render a trained Gaussian decoder for frames × cameras to PNG/mp4 and export .ply frames.

    Example:  dyna render-ggd runs/ggd data/s01 --frames 0:60:2 --cameras cam00,cam08 --out renders/s01
    """
    from avatardyn_models.ggd.render_ggd import render_ggd as run_render
    from dynahuman_tools.dataset import Dataset

    ds = Dataset.open(dataset)
    chosen = parse_frames(frames, ds.frames)
    names = None if cameras is None else [c.strip() for c in cameras.split(",") if c.strip()]
    console = Console()
    result = run_render(run, dataset, out or run / "render", frames=chosen, cameras=names,
                        textures=textures, body_source=body_source, gt_path=gt_path,
                        body_model_path=body_model_path, scale=scale,
                        background=(1.0, 1.0, 1.0) if white else (0.0, 0.0, 0.0), video=video, ply=ply)
    console.print(f"render-ggd: {len(result.frames)} frames × {len(result.cameras)} cameras "
                  f"({result.seconds_per_frame:.2f} s/frame) → {result.out}")
    if result.videos:
        console.print(f"  videos: {', '.join(p.name for p in result.videos)}")
    if result.plys:
        console.print(f"  ply: {len(result.plys)} files in {result.out / 'ply'}")


def register(app: typer.Typer) -> None:
    app.command("render-ggd")(render_ggd)
