"""`dyna demo`: the whole pipeline on the built-in synthetic capture."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console


def demo(
    out: Path = typer.Option(Path("demo_out"), "--out", help="Folder for captures, runs, outputs and report."),
    preset: str = typer.Option("demo", help="Sizes: demo (≤ 15 min on 2 cores) | test (a minute or two)."),
    seed: int = typer.Option(0, help="Seed of the training subject (the held-out one is seed + 1)."),
    workers: int = typer.Option(2, help="Worker processes for per-frame stages."),
    detector: str = typer.Option("mediapipe", help="2D keypoint detector: mediapipe | gt."),
) -> None:
    """The whole method on synthetic subjects: capture → dyna run → train GGD + DTG → dynamize a
    held-out subject with an unseen motion → eval → report.html.

    Re-running resumes: captures, finished stages and finished training runs are kept.

    Example:  dyna demo --out demo_out
    """
    from avatardyn_models.demo import SIZES, run_demo

    if preset not in SIZES:
        raise typer.BadParameter(f"unknown preset '{preset}'; choose from {', '.join(SIZES)}")
    console = Console()
    report = run_demo(out, preset=preset, seed=seed, workers=workers, detector=detector)
    for step, seconds in report.seconds.items():
        console.print(f"  {step:<28} {seconds:7.1f} s")
    console.print(f"  {'total':<28} {sum(report.seconds.values()):7.1f} s")
    if report.failed:
        for stage, units in report.failed.items():
            console.print(f"[red]{stage}: {len(units)} unit(s) failed[/]")
        raise typer.Exit(1)
    if report.eval_table is not None and report.eval_table.is_file():
        console.print(report.eval_table.read_text(encoding="utf-8").split("\n\n")[0])
    console.print(f"report: {report.report}")
    console.print(f"video:  {report.video}")
    console.print(f"4D viewer: dyna view {report.out / 'dynamize'}")


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)
