"""`dyna demo`: the whole pipeline on the built-in synthetic capture."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console


def demo(
    out: Path = typer.Option(Path("demo_out"), "--out", help="Folder for the capture, dataset and report."),
    preset: str = typer.Option("demo", help="Synthetic capture size: demo | test."),
    seed: int = typer.Option(0, help="Seed of the synthetic subject and motion."),
    workers: int = typer.Option(2, help="Worker processes for per-frame stages."),
    detector: str = typer.Option("mediapipe", help="2D keypoint detector: mediapipe | gt."),
) -> None:
    """Synthesize a dome capture, then run every built stage on it.

    Re-running resumes: the capture is kept and finished units are skipped.

    Example:  dyna demo --out demo_out
    """
    from avatardyn_models.demo import run_demo

    console = Console()
    report = run_demo(out, preset=preset, seed=seed, workers=workers, detector=detector)
    for step, seconds in report.seconds.items():
        console.print(f"  {step:<16} {seconds:7.1f} s")
    for step in report.not_built:
        console.print(f"  {step:<16} [yellow]not built yet[/]")
    if report.failed:
        for stage, units in report.failed.items():
            console.print(f"[red]{stage}: {len(units)} unit(s) failed[/]")
        raise typer.Exit(1)
    console.print(f"capture preview: {report.out / 'capture' / 'preview.png'}")
    console.print(f"texture video:   {report.dataset / 'textures'}")
    console.print(f"inspect with:    dyna info {report.dataset}")


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)
