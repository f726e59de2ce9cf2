"""`dyna embed-textures`: photos + posed body → an EXR texture video in textures/."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from cli.common import (
    ADDRESS_HELP,
    BODY_MODEL_PATH_HELP,
    EXECUTOR_HELP,
    FORCE_HELP,
    WAIT_HELP,
    cli_executor,
    parse_frames,
    report_stage,
)


def embed_textures(
    dataset: Annotated[Path, typer.Argument(help="Dataset folder (made by `dyna ingest`).")],
    resolution: Annotated[int, typer.Option(min=8, max=4096, help="Texture size R (R×R texels).")] = 256,
    views: Annotated[int, typer.Option(min=1, help="Cameras per frame, an evenly spread subset.")] = 32,
    body_source: Annotated[str, typer.Option(
        help="Posed body: auto (deform if present, else track) | track | deform | gt "
        "(a `dyna synth` capture's exact GT, to judge textures without tracking errors).")] = "auto",
    gt_path: Annotated[Path | None, typer.Option(
        help="The synthetic capture's gt/ folder for --body-source gt (default: the ingest "
        "source's gt/).")] = None,
    body_model_path: Annotated[Path | None, typer.Option(help=BODY_MODEL_PATH_HELP)] = None,
    identity_frame: Annotated[int | None, typer.Option(
        help="Frame whose texture becomes textures/identity.exr (default: the first frame; "
        "the A-pose has no photos).")] = None,
    compression: Annotated[str, typer.Option(help="EXR compression: zip (lossless) | dwab (lossy, ~half the size).")] = "zip",
    prior: Annotated[float, typer.Option(min=0.0, help="μ: pull toward the splat per unit of a texel's "
                                         "sample weight (0: the plain least-squares fit).")] = 1.0,
    damping: Annotated[float, typer.Option(min=1e-6, help="λ: absolute pull toward the splat (keeps "
                                           "unobserved texels determined).")] = 0.005,
    iterations: Annotated[int, typer.Option(min=0, help="Conjugate-gradient steps from the splat.")] = 4,
    edge_px: Annotated[float, typer.Option(min=0, help="Pixels near a silhouette/occlusion edge "
                                           "are down-weighted over this distance.")] = 3.0,
    align: Annotated[bool | None, typer.Option(
        "--align/--no-align", help="Register the frames to one canonical texture so texels stay "
        "put where the tracked body drifts (default: on, off for --body-source gt).")] = None,
    align_sigma: Annotated[float, typer.Option(min=0.1, help="Smoothing σ (texels) of the "
                                               "alignment's per-frame corrections.")] = 2.0,
    frames: Annotated[str | None, typer.Option(help="Frames, e.g. 10:40:2 or 3,7,9 (default all).")] = None,
    workers: Annotated[int, typer.Option(help="Worker processes (one frame each).")] = 1,
    executor: Annotated[str, typer.Option(help=EXECUTOR_HELP)] = "local",
    address: Annotated[str | None, typer.Option(help=ADDRESS_HELP)] = None,
    preview: Annotated[bool, typer.Option("--preview", help="Also write textures/preview.png "
                                          "(strip over time) and textures/preview.mp4.")] = False,
    force: Annotated[bool, typer.Option("--force", help=FORCE_HELP)] = False,
    wait: Annotated[bool, typer.Option("--wait", help=WAIT_HELP)] = False,
) -> None:
    """Solve each frame's texture from the photos and write textures/%06d.exr + index.json.

    Example:  dyna embed-textures data/subject01 --resolution 256 --views 16 --preview
    """
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.texture.align import AlignConfig
    from dynahuman_tools.texture.embed import SolveConfig
    from dynahuman_tools.texture.stage import EmbedConfig, run_embed_textures
    from dynahuman_tools.texture.views import SampleWeights

    ds = Dataset.open(dataset)
    config = EmbedConfig(
        resolution=resolution, views=views, body_source=body_source,
        gt_path=None if gt_path is None else str(gt_path), compression=compression,
        identity_frame=identity_frame,
        solve=SolveConfig(damping=damping, prior=prior, iterations=iterations,
                          weights=SampleWeights(edge_px=edge_px)),
        align=align, alignment=AlignConfig(smooth_sigma=align_sigma),
    )
    with cli_executor(executor, address, workers) as units_on:
        result = run_embed_textures(ds, config, frames=parse_frames(frames, ds.frames),
                                    body_model_path=body_model_path,
                                    workers=workers, executor=units_on, preview=preview,
                                    force=force, wait=wait)
    console = Console()
    console.print(f"textures: {len(result.frames)} frames at {resolution}² → {result.folder}")
    if result.identity is not None:
        console.print(f"  identity texture: {result.identity}")
    for path in result.preview:
        console.print(f"  preview: {path}")
    _print_drift(console, (ds.stage("textures") or {}).get("summary") or {})
    report_stage(console, "embed-textures", result.report)


def _print_drift(console: Console, summary: dict) -> None:
    """The texture's temporal drift from the stage summary (the stage logs its warning)."""
    drift = summary.get("texture_drift")
    if drift:
        raw = summary.get("texture_drift_raw")
        before = f" ({raw['median']:.3f} before alignment)" if raw else ""
        console.print(f"  texel drift: {drift['median']:.3f} texel/frame median{before}, "
                      f"p90 {drift['p90']:.3f}")


def register(app: typer.Typer) -> None:
    app.command("embed-textures")(embed_textures)
