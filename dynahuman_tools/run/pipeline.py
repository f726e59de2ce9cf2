"""`dyna run`: ingest → reconstruct → markers → track → deform → embed-textures.

Each stage skips the units an earlier run finished, so re-running the pipeline after an
interruption resumes inside the stage that was cut off; a stage that fails stops the
pipeline with its report (the stages after it need its files).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from rich.console import Console

from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import StageError

STAGES = ("ingest", "reconstruct", "markers", "track", "deform", "embed-textures")


@dataclass
class PipelineOptions:
    """What `dyna run` passes on to the stages (each stage's own defaults otherwise)."""

    format: str = "easymocap"
    detector: str = "mediapipe"
    body: str = "anny"
    body_model_path: str | None = None
    texture_resolution: int = 256
    views: int = 32
    workers: int = 1
    follow_symlinks: bool = False  # ingest: read files the capture links to outside its folder
    force: tuple[str, ...] = ()  # stages (names of STAGES after ingest) to compute again
    wait: bool = False  # for another process running a stage, instead of failing


@dataclass
class PipelineReport:
    dataset: Path
    seconds: dict[str, float] = field(default_factory=dict)
    failed: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.failed


def _stage_failures(result) -> dict[str, str]:
    """Failed units of a stage result (the stages return reports of a few shapes)."""
    if hasattr(result, "failed"):
        return dict(result.failed)
    if hasattr(result, "report"):
        return dict(result.report.failed)
    if hasattr(result, "steps"):
        return {f"{step}/{u}": why for step, rep in result.steps.items() for u, why in rep.failed.items()}
    return {}


def _stage_calls(options: PipelineOptions, executor) -> dict[str, Callable[[Dataset], object]]:
    from dynahuman_tools.deform.stage import run_deform
    from dynahuman_tools.markers.stage import MarkersConfig, run_markers
    from dynahuman_tools.recon.stage import reconstruct
    from dynahuman_tools.texture.stage import EmbedConfig, run_embed_textures
    from dynahuman_tools.track.stage import track

    def run(name: str) -> dict:
        return {"workers": options.workers, "executor": executor, "wait": options.wait,
                "force": name in options.force}

    body_path = options.body_model_path
    return {
        "reconstruct": lambda ds: reconstruct(ds, **run("reconstruct")),
        "markers": lambda ds: run_markers(ds, MarkersConfig(detector=options.detector), **run("markers")),
        "track": lambda ds: track(ds, body=options.body, body_model_path=body_path, **run("track")),
        "deform": lambda ds: run_deform(ds, body_model_path=body_path, **run("deform")),
        "embed-textures": lambda ds: run_embed_textures(
            ds, EmbedConfig(resolution=options.texture_resolution, views=options.views),
            body_model_path=body_path, **run("embed-textures"),
        ),
    }


def run_pipeline(
    source: str | Path,
    dataset: str | Path | None = None,
    options: PipelineOptions = PipelineOptions(),
    console: Console | None = None,
    executor=None,
) -> PipelineReport:
    """Run every stage on `source` (a capture, ingested into `dataset`, or a dataset itself).

    `executor`: one executor shared by all stages (e.g. a Ray cluster); default: each
    stage's own local pool of `options.workers`. Returns the wall time per stage; stops
    at the first stage with failed units.
    """
    from dynahuman_tools.ingest import ingest

    unknown = sorted(set(options.force) - set(STAGES[1:]))
    if unknown:
        raise StageError(
            f"--force {unknown[0]!r} is not a stage that can be forced",
            fix=f"choose from {', '.join(STAGES[1:])} (re-ingest with `dyna ingest --overwrite`)",
        )
    console = console or Console(stderr=True)
    source = Path(source)
    is_dataset = (source / "dataset.json").is_file()
    if not source.exists():
        raise StageError("no such capture or dataset folder", path=source,
                         fix="check the path: dyna run CAPTURE DATASET, or dyna run DATASET")
    if not is_dataset and dataset is None:
        raise StageError(
            f"{source} is a capture, not a dataset", path=source,
            fix="give the dataset folder to create: dyna run CAPTURE DATASET --format easymocap",
        )
    root = source if is_dataset else Path(dataset)
    report = PipelineReport(dataset=root)
    calls = {} if is_dataset else {"ingest": lambda _: ingest(
        source, root, format=options.format, workers=options.workers, executor=executor,
        follow_symlinks=options.follow_symlinks, wait=options.wait)}
    calls.update(_stage_calls(options, executor))
    for index, name in enumerate(calls, start=1):
        console.rule(f"[bold]{index}/{len(calls)} {name}")
        start = time.perf_counter()
        result = calls[name](None if name == "ingest" else Dataset.open(root))
        report.seconds[name] = time.perf_counter() - start
        failures = _stage_failures(result)
        if failures:
            report.failed[name] = failures
            break
    return report
