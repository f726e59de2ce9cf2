"""`dyna track`: the three-step body fit (markers → per frame → smoothed chunks)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape

from cli.common import (
    ADDRESS_HELP,
    EXECUTOR_HELP,
    FORCE_HELP,
    WAIT_HELP,
    cli_executor,
    parse_frames,
    report_stage,
)


def track(
    dataset: Path = typer.Argument(..., help="Dataset folder (after `dyna markers`, ideally `dyna reconstruct`)."),
    body: str = typer.Option("anny", help="Body model: anny (built in) or smplx (needs --body-model-path)."),
    body_model_path: Path = typer.Option(None, help="SMPL-X model file or folder (SMPLX_NEUTRAL.npz)."),
    frames: str = typer.Option(None, help="Frames to track, e.g. 0:100 or 3,7,9 (default all)."),
    chunk_frames: int = typer.Option(120, help="Frames per step-3 chunk."),
    chunk_overlap: int = typer.Option(20, help="Overlap of neighbouring step-3 chunks (frames)."),
    min_confidence: float = typer.Option(0.2, help="Markers below this confidence are interpolated."),
    workers: int = typer.Option(1, help="Worker processes for the per-frame and per-chunk steps."),
    executor: str = typer.Option("local", help=EXECUTOR_HELP),
    address: str = typer.Option(None, help=ADDRESS_HELP),
    overlay: bool = typer.Option(False, "--overlay", help="Draw the fitted body over the photos (track/overlay/)."),
    overlay_cameras: str = typer.Option(None, help="Cameras for --overlay, comma-separated (default all)."),
    overlay_frames: str = typer.Option(
        None, help="Frames for --overlay, e.g. 0:60:10, or 'flagged' for the frames whose residual "
                   "stands out (default all)."),
    force: bool = typer.Option(False, "--force", help=FORCE_HELP),
    wait: bool = typer.Option(False, "--wait", help=WAIT_HELP),
) -> None:
    """Fit the body model to the markers and point clouds; write track/body.npz and
    track/residuals.png.

    Example:  dyna track data/subject01 --workers 2 --overlay --overlay-cameras cam00,cam08
    """
    from dynahuman_tools.dataset import Dataset
    from dynahuman_tools.track import TrackConfig
    from dynahuman_tools.track import track as run

    ds = Dataset.open(dataset)
    try:
        config = TrackConfig(chunk_frames=chunk_frames, chunk_overlap=chunk_overlap,
                             min_confidence=min_confidence)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None
    console = Console()
    with cli_executor(executor, address, workers) as units_on:
        report = run(ds, config, body=body, body_model_path=body_model_path,
                     frames=parse_frames(frames, ds.frames), workers=workers, executor=units_on,
                     force=force, wait=wait)
    for step, step_report in report.steps.items():
        report_stage(console, f"track {step}", step_report)
    summary = report.summary
    console.print(
        f"wrote {summary['result']}: {summary['frames']} frames, {summary['chunks']} chunk(s); "
        f"median marker residual step 1/2/3: {summary['median_markers_step1_mm']} / "
        f"{summary['median_markers_step2_mm']} / {summary['median_markers_step3_mm']} mm; "
        f"{summary['frames_markers_interpolated']} frame(s) with interpolated markers, "
        f"{summary['frames_without_points']} without a point cloud"
    )
    _report_checks(console, summary, dataset)
    if overlay:
        from dynahuman_tools.track.overlay import write_track_overlays

        flagged = overlay_frames == FLAGGED
        written = write_track_overlays(
            ds, frames=None if flagged else parse_frames(overlay_frames, ds.frames),
            body_model_path=body_model_path, flagged=flagged,
            cameras=None if overlay_cameras is None else overlay_cameras.split(","),
        )
        if flagged and not written:
            console.print("no frame is flagged: no overlay to draw")
        else:
            console.print(f"wrote {len(written)} overlay image(s) to {ds.stage_dir('track') / 'overlay'}")


FLAGGED = "flagged"


def _report_checks(console: Console, summary: dict, dataset: Path) -> None:
    """What the step-3 guard did, and the frames flagged for a residual far above the others."""
    parts = []
    if summary["step3_resolved"]:
        parts.append(f"{len(summary['step3_resolved'])} frame(s) re-solved with less smoothing "
                     f"{frame_list(summary['step3_resolved'])}")
    if summary["step3_fallback"]:
        parts.append(f"{len(summary['step3_fallback'])} given step 2's pose {frame_list(summary['step3_fallback'])}")
    if parts:
        console.print("step 3 kept step 2's fit: " + ", ".join(parts))
    flagged = summary["flagged"]
    if flagged:
        console.print(f"[yellow]{len(flagged)} frame(s) flagged, residual far above the others:[/] "
                      f"{frame_list(flagged)}; look at them with "
                      f"`dyna track {escape(str(dataset))} --overlay --overlay-frames {FLAGGED}`")


def frame_list(frames: list[int], limit: int = 12) -> str:
    """'[3, 7, 9]', or the first `limit` frames and how many more."""
    shown = ", ".join(str(f) for f in frames[:limit])
    more = f", … (+{len(frames) - limit})" if len(frames) > limit else ""
    return f"[{shown}{more}]"


def register(app: typer.Typer) -> None:
    app.command("track")(track)
