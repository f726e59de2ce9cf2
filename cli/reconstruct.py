"""`dyna reconstruct`: per-frame point clouds from the masks."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

from cli.common import (
    ADDRESS_HELP,
    EXECUTOR_HELP,
    FORCE_HELP,
    WAIT_HELP,
    cli_executor,
    parse_frames,
    report_stage,
)


def reconstruct(
    dataset: Path = typer.Argument(..., help="Dataset folder (made by `dyna ingest`)."),
    voxel: float = typer.Option(0.008, help="Fine grid spacing in meters."),
    max_misses: int = typer.Option(0, help="Views allowed to reject a point (bad masks)."),
    points: int = typer.Option(60000, help="Points sampled per frame."),
    mesh: bool = typer.Option(False, "--mesh", help="Also write a screened-Poisson mesh to recon/mesh/."),
    frames: str = typer.Option(None, help="Frames to process, e.g. 0:300:2 or 3,7,9 (default all)."),
    workers: int = typer.Option(1, help="Worker processes."),
    executor: str = typer.Option("local", help=EXECUTOR_HELP),
    address: str = typer.Option(None, help=ADDRESS_HELP),
    force: bool = typer.Option(False, "--force", help=FORCE_HELP),
    wait: bool = typer.Option(False, "--wait", help=WAIT_HELP),
) -> None:
    """Carve a visual hull per frame and write oriented, coloured points to recon/.

    Example:  dyna reconstruct data/subject01 --workers 2 --max-misses 1
    """
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.recon.frame import ReconConfig
    from dynahuman_tools.recon.stage import reconstruct as run

    ds = Dataset.open(dataset)
    config = ReconConfig(voxel=voxel, max_misses=max_misses, points=points, poisson_mesh=mesh)
    with cli_executor(executor, address, workers) as units_on:
        report = run(ds, config, frames=parse_frames(frames, ds.frames), workers=workers, executor=units_on,
                     force=force, wait=wait)
    report_stage(Console(), "reconstruct", report)


def register(app: typer.Typer) -> None:
    app.command("reconstruct")(reconstruct)
