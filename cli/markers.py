"""`dyna markers`: 2D keypoints per view → robust 3D markers."""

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


def markers(
    dataset: Annotated[Path, typer.Argument(help="Dataset folder (made by `dyna ingest`).")],
    detector: Annotated[str, typer.Option(help="mediapipe | openpose-json | easymocap-json | gt "
                                          "(gt: project a `dyna synth` capture's GT markers).")] = "mediapipe",
    keypoints_dir: Annotated[Path | None, typer.Option(
        help="Folder with one sub-folder of JSON files per camera (openpose-json; "
        "easymocap-json defaults to the capture's annots/).")] = None,
    gt: Annotated[Path | None, typer.Option(help="GT markers for --detector gt (default: the "
                                            "capture's gt/markers3d.npz).")] = None,
    model_complexity: Annotated[int, typer.Option(min=0, max=2, help="BlazePose model: 0 lite, "
                                                  "1 full, 2 heavy.")] = 1,
    min_views: Annotated[int, typer.Option(min=2, help="Views that must agree on a marker.")] = 2,
    reproj_thresh: Annotated[float, typer.Option(min=0.1, help="RANSAC inlier threshold in pixels.")] = 10.0,
    frames: Annotated[str | None, typer.Option(help="Frames to process, e.g. 10:40:2 or 3,7,9 "
                                               "(default all).")] = None,
    workers: Annotated[int, typer.Option(help="Worker processes for detection.")] = 1,
    executor: Annotated[str, typer.Option(help=EXECUTOR_HELP)] = "local",
    address: Annotated[str | None, typer.Option(help=ADDRESS_HELP)] = None,
    overlay: Annotated[bool, typer.Option("--overlay", help="Write markers/overlay/<cam>/%06d.jpg.")] = False,
    overlay_cameras: Annotated[str | None, typer.Option(help="Cameras to overlay, e.g. cam00,cam03 "
                                                        "(default all).")] = None,
    overlay_frames: Annotated[str | None, typer.Option(help="Frames to overlay, e.g. 0,10 or 0:40:10 "
                                                       "(default all).")] = None,
    force: Annotated[bool, typer.Option("--force", help=FORCE_HELP)] = False,
    wait: Annotated[bool, typer.Option("--wait", help=WAIT_HELP)] = False,
) -> None:
    """Detect 2D keypoints in every view and triangulate 3D markers into markers/.

    Example:  dyna markers data/subject01 --detector mediapipe --workers 2 --overlay --overlay-frames 0,10
    """
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.markers import MarkersConfig, run_markers

    ds = Dataset.open(dataset)
    config = MarkersConfig(
        detector=detector, keypoints_dir=None if keypoints_dir is None else str(keypoints_dir),
        gt_path=None if gt is None else str(gt), model_complexity=model_complexity,
        min_views=min_views, reproj_thresh=reproj_thresh,
    )
    with cli_executor(executor, address, workers) as units_on:
        result = run_markers(
            ds, config, frames=parse_frames(frames, ds.frames), workers=workers, executor=units_on,
            overlay=overlay, overlay_frames=parse_frames(overlay_frames, ds.frames),
            overlay_cameras=None if overlay_cameras is None else [c.strip() for c in overlay_cameras.split(",")],
            force=force, wait=wait,
        )
    console = Console()
    summary = result.summary
    console.print(f"markers: {summary['markers_accepted']:.0%} of markers accepted over "
                  f"{summary['frames']} frames → {result.markers3d}")
    for name, s in summary["cameras"].items():
        if s["median_px"] is not None:
            console.print(f"  {name}: median {s['median_px']:.2f} px, p90 {s['p90_px']:.2f} px, "
                          f"inliers {s['inlier_ratio']:.0%}")
    for warning in summary["warnings"]:
        console.print(f"[yellow]warning:[/] {warning}")
    for frame, reason in summary["frames_without_markers"].items():
        console.print(f"  frame {frame}: no markers ({reason})")
    report_stage(console, "markers (detection)", result.report)


def register(app: typer.Typer) -> None:
    app.command("markers")(markers)
