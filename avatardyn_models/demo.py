"""The end-to-end demo behind `dyna demo` / `make demo`, on the built-in synthetic capture.

Every step runs the real code at small sizes. Steps whose stage is not in the toolkit yet
are listed as "not built yet" so the demo stays honest about what it exercised.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from dynahuman_tools.dataset import Dataset
from dynahuman_tools.ingest import ingest
from dynahuman_tools.recon.stage import reconstruct
from dynahuman_tools.synth import preset as synth_preset
from dynahuman_tools.synth import synthesize

# The pipeline after ingest, in order; each entry moves to `_built_steps` when it lands.
NOT_BUILT_YET = [
    "markers",
    "track",
    "deform",
    "embed-textures",
    "train ggd",
    "train dtg",
    "dynamize",
    "eval",
    "report",
]


@dataclass
class DemoReport:
    out: Path
    dataset: Path
    seconds: dict[str, float] = field(default_factory=dict)
    not_built: list[str] = field(default_factory=lambda: list(NOT_BUILT_YET))


def _timed(report: DemoReport, name: str, fn: Callable[[], object]) -> object:
    start = time.perf_counter()
    result = fn()
    report.seconds[name] = time.perf_counter() - start
    return result


def run_demo(out: str | Path, *, preset: str = "demo", seed: int = 0, workers: int = 2) -> DemoReport:
    """Synthesize a capture into `out/capture`, ingest it into `out/dataset`, run what exists."""
    out = Path(out)
    capture, dataset = out / "capture", out / "dataset"
    report = DemoReport(out=out, dataset=dataset)
    config = synth_preset(preset, seed=seed, preview=True)
    _timed(report, "synth", lambda: synthesize(capture, config, progress=True))
    _timed(report, "ingest", lambda: ingest(capture, dataset, format="easymocap", workers=workers))
    ds = Dataset.open(dataset)
    _timed(report, "reconstruct", lambda: reconstruct(ds, workers=workers))
    return report
