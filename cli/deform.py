"""`dyna deform`: per-frame cloth displacements and static hair fitted to the point clouds."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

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


def deform(
    dataset: Annotated[Path, typer.Argument(help="Dataset folder (tracked, with recon/ point clouds).")],
    body_source: Annotated[str, typer.Option(help="track (track/body.npz) | gt (the ground-truth body "
                                             "of the `dyna synth` capture the dataset came from).")] = "track",
    body_model_path: Annotated[Path | None, typer.Option(help="SMPL-X model file (default: the one "
                                                         "tracked with).")] = None,
    chunk_frames: Annotated[int, typer.Option(min=2, help="Frames per chunk (stage unit).")] = 20,
    chunk_overlap: Annotated[int, typer.Option(min=1, help="Frames shared by neighbouring chunks.")] = 4,
    max_offset: Annotated[float, typer.Option(min=0.001, help="Bound on the displacement (m).")] = 0.04,
    smooth_weight: Annotated[float, typer.Option(min=0.0, help="Laplacian smoothness weight.")] = 0.5,
    temporal_weight: Annotated[float, typer.Option(min=0.0, help="Weight between neighbouring frames.")] = 1.0,
    frames: Annotated[str | None, typer.Option(help="Frames, e.g. 0:100 or 3,7,9 (default all tracked).")] = None,
    workers: Annotated[int, typer.Option(min=1, help="Worker processes (one chunk each).")] = 1,
    executor: Annotated[str, typer.Option(help=EXECUTOR_HELP)] = "local",
    address: Annotated[str | None, typer.Option(help=ADDRESS_HELP)] = None,
    overlay: Annotated[bool, typer.Option("--overlay", help="Write deform/overlay/<cam>/%06d.jpg.")] = False,
    overlay_cameras: Annotated[str | None, typer.Option(help="Cameras to overlay, e.g. cam00,cam03 "
                                                        "(default all).")] = None,
    overlay_frames: Annotated[str | None, typer.Option(help="Frames to overlay, e.g. 0,30 or 0:60:10 "
                                                       "(default all).")] = None,
    force: Annotated[bool, typer.Option("--force", help=FORCE_HELP)] = False,
    wait: Annotated[bool, typer.Option("--wait", help=WAIT_HELP)] = False,
) -> None:
    """Fit canonical cloth displacements per frame (chunks with overlap) and a static hair
    displacement to the point clouds; writes deform/cloth.npz and deform/surface_error.png.

    Example:  dyna deform data/subject01 --workers 2 --overlay --overlay-cameras cam00 --overlay-frames 0:60:20
    """
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.deform import DeformConfig, run_deform
    from dynahuman_tools.errors import DynaError

    ds = Dataset.open(dataset)
    try:
        config = DeformConfig(chunk_frames=chunk_frames, chunk_overlap=chunk_overlap, max_offset=max_offset,
                              smooth_weight=smooth_weight, temporal_weight=temporal_weight)
    except ValueError as e:
        raise DynaError(str(e), fix="choose --chunk-overlap between 1 and half of --chunk-frames") from None
    with cli_executor(executor, address, workers) as units_on:
        result = run_deform(
            ds, config, frames=parse_frames(frames, ds.frames), body_source=body_source,
            body_model_path=body_model_path, workers=workers, executor=units_on, overlay=overlay,
            overlay_cameras=None if overlay_cameras is None else [c.strip() for c in overlay_cameras.split(",")],
            overlay_frames=parse_frames(overlay_frames, ds.frames), force=force, wait=wait,
        )
    console = Console()
    s = result.summary
    if s:
        console.print(f"deform ({s['body_source']} body): {s['frames']} frames in {s['chunks']} chunks; "
                      f"median cloud → body {s['error_before_mm']} mm → {s['error_after_mm']} mm; "
                      f"{s['supported_fraction']:.0%} of vertices supported → {result.cloth}")
        if s["frames_without_points"]:
            console.print(f"  [yellow]frames without a point cloud (interpolated):[/] {s['frames_without_points']}")
        if result.overlays:
            console.print(f"  {len(result.overlays)} overlay image(s) in {ds.stage_dir('deform') / 'overlay'}")
    report_stage(console, "deform", result.report)


def register(app: typer.Typer) -> None:
    app.command("deform")(deform)
