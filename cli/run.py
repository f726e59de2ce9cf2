"""`dyna run`: the whole capture-processing chain, resumable."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

from cli.common import ADDRESS_HELP, EXECUTOR_HELP, WAIT_HELP, cli_executor


def run(
    source: Path = typer.Argument(..., help="A capture folder (then give DATASET) or an existing dataset."),
    dataset: Path = typer.Argument(None, help="Dataset folder to create from the capture."),
    format: str = typer.Option("easymocap", "--format", "-f", help="Capture layout for ingest."),
    detector: str = typer.Option("mediapipe", help="2D keypoint detector: mediapipe | gt | openpose-json | easymocap-json."),
    body: str = typer.Option("anny", help="Body model: anny | smplx."),
    body_model_path: Path = typer.Option(None, help="Folder of the SMPL-X model files (with --body smplx)."),
    resolution: int = typer.Option(256, help="Texture resolution."),
    views: int = typer.Option(32, help="Cameras used per frame for texture embedding."),
    workers: int = typer.Option(1, help="Worker processes for per-frame stages."),
    executor: str = typer.Option("local", help=EXECUTOR_HELP),
    address: str = typer.Option(None, help=ADDRESS_HELP),
    follow_symlinks: bool = typer.Option(False, "--follow-symlinks", help="Ingest: read files the capture "
                                         "links to outside its folder (refused otherwise)."),
    force: list[str] = typer.Option([], "--force", help="Compute this stage again, even its finished units "
                                    "(repeatable): reconstruct | markers | track | deform | embed-textures."),
    wait: bool = typer.Option(False, "--wait", help=WAIT_HELP),
) -> None:
    """Ingest → reconstruct → markers → track → deform → embed-textures, skipping finished work.

    Example:  dyna run captures/seq01 data/seq01 --format easymocap --workers 2
    """
    from dynahuman_tools.run.pipeline import PipelineOptions, run_pipeline

    console = Console()
    options = PipelineOptions(format=format, detector=detector, body=body,
                              body_model_path=None if body_model_path is None else str(body_model_path),
                              texture_resolution=resolution, views=views, workers=workers,
                              follow_symlinks=follow_symlinks, force=tuple(force), wait=wait)
    with cli_executor(executor, address, workers) as chosen:
        report = run_pipeline(source, dataset, options, console=console, executor=chosen)
    for stage, seconds in report.seconds.items():
        console.print(f"  {stage:<16} {seconds:8.1f} s")
    for stage, failed in report.failed.items():
        console.print(f"[red]{stage} failed[/] for {len(failed)} unit(s); fix and re-run to resume:")
        for unit, reason in sorted(failed.items())[:10]:
            console.print(f"  {unit}: {reason}", markup=False)
        raise typer.Exit(1)
    console.print(f"texture video: {report.dataset / 'textures'}")


def register(app: typer.Typer) -> None:
    app.command("run")(run)
