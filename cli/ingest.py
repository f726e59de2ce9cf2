"""`dyna ingest`: import a multi-view capture into a dataset folder."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from cli.common import ADDRESS_HELP, EXECUTOR_HELP, WAIT_HELP, cli_executor

FORMATS_HELP = "easymocap, zju, colmap, actorshq, mvhumanpp, folders"


def ingest(
    src: Annotated[Path, typer.Argument(help="Capture folder (its layout is given by --format).")],
    dataset: Annotated[Path, typer.Argument(help="Output dataset folder (created).")],
    format: Annotated[str, typer.Option("--format", "-f", help=f"Capture layout: {FORMATS_HELP}.")],
    calib: Annotated[Path | None, typer.Option(
        help="Calibration for --format folders (cameras.json, intri.yml, calibration.csv, "
        "annots.npy, a COLMAP model, ...).")] = None,
    frames: Annotated[str | None, typer.Option(
        help="Frame range START:STOP[:STEP] over the frame numbers in the file names, "
        "e.g. 0:300:2 (default all).")] = None,
    cameras: Annotated[str | None, typer.Option(help="Comma-separated cameras (default all).")] = None,
    allow_missing: Annotated[bool, typer.Option(
        "--allow-missing", help="Keep the frames all cameras share instead of failing on gaps.")] = False,
    resize: Annotated[str | None, typer.Option(help="Longest side in pixels (never upscales), or WxH.")] = None,
    undistort: Annotated[bool, typer.Option(
        "--undistort", help="Write undistorted images (cameras get zero distortion).")] = False,
    jpeg_quality: Annotated[int, typer.Option(help="JPEG quality of the written images.")] = 95,
    image_format: Annotated[str, typer.Option(help="Written image format: jpg or png.")] = "jpg",
    masks: Annotated[str, typer.Option(
        help="Masks: auto (copy if the capture has them), copy, background, chroma or none.")] = "auto",
    background: Annotated[Path | None, typer.Option(
        help="Folder of clean background plates <camera>.png (for --masks background).")] = None,
    chroma_key: Annotated[str | None, typer.Option(
        help="Screen colour R,G,B for --masks chroma (default 0,255,0).")] = None,
    mask_threshold: Annotated[float | None, typer.Option(
        help="Threshold of computed masks: RGB distance to the plate (default 30) or "
        "hue-saturation distance to the key (default 0.4).")] = None,
    subject: Annotated[str | None, typer.Option(help="Subject name (default: the capture folder's name).")] = None,
    fps: Annotated[float | None, typer.Option(help="Frame rate (default: the videos' rate, or 30).")] = None,
    up_axis: Annotated[str | None, typer.Option(
        help="World up axis, e.g. +z (default: from the source, or the axis the cameras agree on).")] = None,
    workers: Annotated[int, typer.Option(help="Worker processes.")] = 1,
    executor: Annotated[str, typer.Option(help=EXECUTOR_HELP)] = "local",
    address: Annotated[str | None, typer.Option(help=ADDRESS_HELP)] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace a different dataset in DATASET.")] = False,
    follow_symlinks: Annotated[bool, typer.Option(
        "--follow-symlinks", help="Read files the capture links to outside its folder (refused otherwise).")] = False,
    wait: Annotated[bool, typer.Option("--wait", help=WAIT_HELP)] = False,
) -> None:
    """Check a capture completely, then write images, masks and cameras into a dataset.

    Nothing is written if any check fails (cameras, frames, sizes, files, masks, links).
    DATASET must lie outside SRC. Re-running the same command resumes: finished frames are kept.

    Example:  dyna ingest captures/seq01 data/seq01 --format easymocap --frames 0:300:2 --resize 1024 --workers 2
    """
    from dynahuman_tools.ingest import empty_masks, full_masks
    from dynahuman_tools.ingest import ingest as run

    with cli_executor(executor, address, workers) as units_on:
        ds = run(
            src, dataset, format=format, calib=calib, frames=frames,
            cameras=[c.strip() for c in cameras.split(",") if c.strip()] if cameras else None,
            allow_missing=allow_missing, resize=resize, undistort=undistort, jpeg_quality=jpeg_quality,
            image_format=image_format, masks=masks, background_dir=background, chroma_key=chroma_key,
            mask_threshold=mask_threshold, subject=subject, fps=fps, up_axis=up_axis,
            workers=workers, executor=units_on, overwrite=overwrite, follow_symlinks=follow_symlinks,
            wait=wait,
        )
    console = Console()
    console.print(
        f"ingested {len(ds.camera_names)} cameras × {len(ds.frames)} frames into {ds.root} "
        f"(masks: {ds.source['masks']['method']}, up axis {ds.up_axis})"
    )
    for cam, frames_empty in empty_masks(ds).items():
        console.print(f"[yellow]warning:[/] camera '{cam}': empty mask in frames {frames_empty}")
    for cam, frames_full in full_masks(ds).items():
        console.print(f"[yellow]warning:[/] camera '{cam}': mask covers the whole image in frames {frames_full}")
    links = ds.source.get("symlinks")
    if links:
        console.print(f"[yellow]note:[/] {links['files']} file(s) read through symlinks, "
                      f"{links['outside']} of them outside {src}")


def register(app: typer.Typer) -> None:
    app.command("ingest")(ingest)
