"""`dyna export-mesh`: a stage's posed body meshes as PLY files with UVs."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

from cli.common import parse_frames


def export_mesh(
    dataset: Path = typer.Argument(..., help="Dataset folder."),
    out: Path = typer.Option(..., "--out", help="Folder for the <frame>.ply meshes."),
    stage: str = typer.Option("track", help="Whose result to export: track | deform (track + cloth displacements)."),
    frames: str = typer.Option(None, help="Frames, e.g. 0:300:10 or 3,7,9 (default all tracked)."),
    body_model_path: Path = typer.Option(None, help="SMPL-X model file (default: the one tracked with, "
                                         "if .npz; a .pkl must be given here)."),
) -> None:
    """Write the posed body mesh of each frame as a binary PLY with normals and UVs (s, t),
    for Blender or comparisons against ground truth.

    Example:  dyna export-mesh data/subject01 --stage track --frames 0:60:10 --out meshes/
    """
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.track import export_meshes

    ds = Dataset.open(dataset)
    written = export_meshes(ds, out, stage=stage, frames=parse_frames(frames, ds.frames),
                            body_model_path=body_model_path)
    Console().print(f"wrote {len(written)} mesh(es) to {out}")


def register(app: typer.Typer) -> None:
    app.command("export-mesh")(export_mesh)
