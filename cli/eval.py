"""`dyna eval`: PSNR/SSIM/LPIPS/FID/FVD of rendered methods against a reference dataset."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from cli.common import parse_frames


def _parse_methods(specs: list[str]) -> dict[str, Path]:
    methods: dict[str, Path] = {}
    for spec in specs:
        name, sep, folder = spec.partition("=")
        if not sep or not name.strip() or not folder.strip():
            raise typer.BadParameter(
                f"--method {spec!r}: write NAME=RENDER_DIR, e.g. ours=out/renders/ours"
            )
        if name.strip() in methods:
            raise typer.BadParameter(f"--method {name.strip()!r} is given twice")
        methods[name.strip()] = Path(folder.strip())
    return methods


def eval_command(
    reference: Annotated[
        Path, typer.Option(help="Reference dataset (the capture the methods re-render).")
    ],
    method: Annotated[
        list[str],
        typer.Option(help="NAME=RENDER_DIR with <camera>/%06d.png renders; repeat per method."),
    ],
    out: Annotated[Path, typer.Option(help="Folder for eval.json and eval.md.")],
    frames: Annotated[
        str | None,
        typer.Option(
            help="Candidate frames, e.g. 0:120 or 3,7,9 (default: every reference frame rendered)."
        ),
    ] = None,
    frame_step: Annotated[
        int, typer.Option(min=1, help="Reconstruction metrics on every N-th frame.")
    ] = 10,
    views: Annotated[
        int, typer.Option(min=1, help="Evenly spaced cameras for reconstruction metrics.")
    ] = 4,
    cameras: Annotated[
        str | None,
        typer.Option(
            help="Reconstruction cameras, e.g. cam00,cam06 (default: --views evenly spaced)."
        ),
    ] = None,
    generative_camera: Annotated[
        str | None,
        typer.Option(help="Camera for FID/FVD (default: the one most facing the subject)."),
    ] = None,
    crop: Annotated[
        int, typer.Option(min=16, help="Side of the subject crops for FID/FVD (px).")
    ] = 512,
    lpips_weights: Annotated[
        list[Path] | None,
        typer.Option(
            help="LPIPS weights (.safetensors or a state dict .pth); repeat to merge a backbone "
            "file and a linear-layer file. Without it LPIPS is skipped."
        ),
    ] = None,
    inception: Annotated[
        Path | None, typer.Option(help="TorchScript Inception-v3 .pt for FID (skipped without it).")
    ] = None,
    i3d: Annotated[
        Path | None, typer.Option(help="TorchScript I3D .pt for FVD (skipped without it).")
    ] = None,
    fvd_clip: Annotated[int, typer.Option(min=1, help="Frames per FVD clip.")] = 16,
    extra: Annotated[
        Path | None,
        typer.Option(
            help="JSON {method: {column: number}} of extra columns, e.g. dynamics energy."
        ),
    ] = None,
) -> None:
    """Compare rendered methods with a reference capture; write a paper-style table.

    Example:  dyna eval --reference data/s02 --method ours=out/renders/ours
    --method static_lbs=out/renders/static_lbs --out out/eval --lpips-weights alex.safetensors
    """
    from avatardyn_models.metrics.evaluate import evaluate, read_extra
    from dynahuman_tools.dataset import Dataset

    methods = _parse_methods(method)
    chosen = parse_frames(frames, Dataset.open(reference).frames)
    names = None if cameras is None else [c.strip() for c in cameras.split(",") if c.strip()]
    console = Console()
    with console.status("evaluating") as status:
        table = evaluate(
            reference,
            methods,
            out,
            frames=chosen,
            frame_step=frame_step,
            views=views,
            cameras=names,
            generative_camera=generative_camera,
            crop=crop,
            lpips_weights=lpips_weights,
            inception=inception,
            i3d=i3d,
            fvd_clip=fvd_clip,
            extra=None if extra is None else read_extra(extra),
            progress=lambda step, done, total: status.update(f"{step}: {done}/{total}"),
        )
    view = Table(title=f"eval: {escape(str(reference))}")
    view.add_column("Method")
    for key in table.columns:
        view.add_column(escape(table.labels[key]), justify="right")
    for name in table.rows:
        view.add_row(escape(name), *(table.cell(name, key) for key in table.columns))
    console.print(view)
    p = table.protocol
    console.print(
        f"  reconstruction: {len(p['frames'])} frames × {', '.join(p['cameras'])} (subject crops); "
        f"generative: {p['generative_camera']} ({escape(p['generative_camera_choice'])})",
        emoji=False,
    )
    for note in table.notes:
        console.print(f"  {escape(note)}", emoji=False)
    console.print(f"eval: {out / 'eval.md'}, {out / 'eval.json'}")


def register(app: typer.Typer) -> None:
    app.command("eval")(eval_command)
