"""`dyna sample-dtg`: generate a dynamic texture video for an identity texture and a motion."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console


def sample_dtg(
    run: Annotated[Path, typer.Argument(help="DTG run folder (from `dyna train dtg`).")],
    identity: Annotated[Path, typer.Option(help="Identity texture EXR (layers color + normal).")],
    motion: Annotated[str, typer.Option(help="Motion .npz (pose [F,J,3], transl, shape) or "
                                        "`dyna synth` motions, e.g. walk+reach.")],
    out: Annotated[Path, typer.Option(help="Output texture folder.")],
    frames: Annotated[int, typer.Option(help="Frames for a named motion.")] = 60,
    steps: Annotated[int, typer.Option(min=1, help="Euler steps.")] = 30,
    shift: Annotated[float | None, typer.Option(help="Schedule shift (default: the run's).")] = None,
    window: Annotated[int, typer.Option(help="Frames per window (wan: 4k+1).")] = 49,
    overlap: Annotated[int, typer.Option(help="Frames shared by neighbouring windows.")] = 5,
    lora_scale: Annotated[float | None, typer.Option(help="LoRA scale (wan; paper 1.0 / 0.8).")] = None,
    seed: Annotated[int, typer.Option()] = 0,
) -> None:
    """Write out/%06d.exr (color, normal), index.json, valid.png and preview.mp4.

    Example:  dyna sample-dtg runs/dtg --identity out/demo/gt/textures/identity.exr --motion jog+wave --out gen/
    """
    from avatardyn_models.dtg.sample import sample_from_motion

    paths = sample_from_motion(run, identity, motion, out, steps=steps, shift=shift, window=window,
                               overlap=overlap, lora_scale=lora_scale, seed=seed, frames=frames)
    Console().print(f"{len(paths)} texture frames → {out} (preview.mp4)")


def register(app: typer.Typer) -> None:
    app.command("sample-dtg")(sample_dtg)
