"""`dyna info`: what a dataset holds — cameras, frames, source, stages, disk usage."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.filesize import decimal
from rich.table import Table

from dynahuman_tools.dataset import Dataset


def register(app: typer.Typer) -> None:
    app.command("info")(info)


def info(
    dataset: Annotated[Path, typer.Argument(help="Dataset folder (written by `dyna ingest`).")],
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object instead of tables.")
    ] = False,
) -> None:
    """Show a dataset's cameras, frames, source, stages and disk usage.

    Example: dyna info data/demo --json
    """
    ds = Dataset.open(dataset)
    summary = ds.describe()
    if as_json:
        typer.echo(json.dumps(summary, indent=2))
    else:
        console = Console()
        _print_summary(summary, console)
        _print_track_checks(ds.stage("track"), console)
        _print_texture_drift(ds.stage("textures"), console)


def _print_summary(s: dict, console: Console) -> None:
    frames = s["frames"]
    span = f"{frames['first']}..{frames['last']}" + ("" if frames["contiguous"] else " (with gaps)")
    overview = Table.grid(padding=(0, 2))
    for key, value in [
        ("dataset", s["root"]),
        ("subject", s["subject"]),
        ("frames", f"{frames['count']}  ({span})"),
        ("fps", f"{s['fps']:g}"),
        ("up axis", s["up_axis"]),
        ("source", ", ".join(f"{k}={v}" for k, v in s["source"].items()) or "-"),
        ("created", f"{s['created']} with toolkit {s['tool_version']}"),
    ]:
        overview.add_row(f"[bold]{key}[/]", str(value))
    console.print(overview)

    cameras = Table(title=f"cameras ({len(s['cameras'])})", title_justify="left")
    for column in ("name", "resolution", "fx", "fy", "cx", "cy", "distortion"):
        cameras.add_column(column, justify="left" if column == "name" else "right")
    for c in s["cameras"]:
        cameras.add_row(
            c["name"],
            f"{c['width']}x{c['height']}",
            f"{c['fx']:.1f}",
            f"{c['fy']:.1f}",
            f"{c['cx']:.1f}",
            f"{c['cy']:.1f}",
            "yes" if c["distortion"] else "no",
        )
    console.print(cameras)

    stages = Table(title="stages", title_justify="left")
    for column in ("stage", "status", "units done", "failed", "finished", "folder"):
        stages.add_column(column)
    for st in s["stages"]:
        total = "?" if st["units_total"] is None else st["units_total"]
        stages.add_row(
            st["name"],
            st["status"],
            f"{st['units_done']}/{total}",
            str(st["failed"] or ""),
            st["finished"] or "",
            "yes" if st["folder"] else "no",
        )
    console.print(stages if s["stages"] else "[dim]no stages run yet[/]")

    usage = Table(title=f"disk usage ({decimal(s['disk_total'])})", title_justify="left")
    usage.add_column("folder")
    usage.add_column("size", justify="right")
    for folder, size in s["disk_usage"].items():
        usage.add_row("(top-level files)" if folder == "." else folder + "/", decimal(size))
    console.print(usage)


def _print_track_checks(record: dict | None, console: Console) -> None:
    """The frames `dyna track` flagged, and those its step-3 guard re-solved or reverted."""
    summary = (record or {}).get("summary") or {}
    if "flagged" not in summary:
        return
    from cli.track import FLAGGED, frame_list

    flagged = summary["flagged"]
    line = (f"[yellow]{len(flagged)} frame(s) flagged[/] (residual far above the others) {frame_list(flagged)}; "
            f"overlays: dyna track DATASET --overlay --overlay-frames {FLAGGED}") if flagged else "no frame flagged"
    console.print(f"track: {line}; step 3 re-solved {len(summary['step3_resolved'])} frame(s) and gave "
                  f"{len(summary['step3_fallback'])} frame(s) step 2's pose to keep step 2's fit")


def _print_texture_drift(record: dict | None, console: Console) -> None:
    """How far the texels move between frames (`texture.stability`), and its warning."""
    summary = (record or {}).get("summary") or {}
    drift, raw = summary.get("texture_drift"), summary.get("texture_drift_raw")
    if not drift:
        return
    before = f", {raw['median']:.3f} before alignment" if raw else ", not aligned"
    console.print(f"textures: texel drift {drift['median']:.3f} texel/frame median "
                  f"(p90 {drift['p90']:.3f}{before})")
    for warning in summary.get("warnings", []):
        console.print(f"[yellow]warning:[/] {warning}")
