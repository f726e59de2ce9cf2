"""The end-to-end demo behind `dyna demo` / `make demo`, on the built-in synthetic capture.

Every step runs the real code at small sizes. Steps of the method that are not in the
toolkit yet are listed as "not built yet" so the demo stays honest about what it ran.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from dynahuman_tools.run.pipeline import PipelineOptions, run_pipeline
from dynahuman_tools.synth import preset as synth_preset
from dynahuman_tools.synth import synthesize

# The steps after the capture-processing chain, in order.
NOT_BUILT_YET = ["train ggd", "train dtg", "dynamize", "eval", "report"]


@dataclass
class DemoReport:
    out: Path
    dataset: Path
    seconds: dict[str, float] = field(default_factory=dict)
    failed: dict[str, dict[str, str]] = field(default_factory=dict)
    not_built: list[str] = field(default_factory=lambda: list(NOT_BUILT_YET))


def run_demo(
    out: str | Path, *, preset: str = "demo", seed: int = 0, workers: int = 2, detector: str = "mediapipe"
) -> DemoReport:
    """Synthesize a capture into `out/capture`, then run `dyna run` on it into `out/dataset`."""
    out = Path(out)
    capture, dataset = out / "capture", out / "dataset"
    report = DemoReport(out=out, dataset=dataset)
    start = time.perf_counter()
    if not (capture / "synth.json").is_file():
        synthesize(capture, synth_preset(preset, seed=seed, preview=True), progress=True)
    report.seconds["synth"] = time.perf_counter() - start
    pipeline = run_pipeline(capture, dataset, PipelineOptions(detector=detector, workers=workers))
    report.seconds.update(pipeline.seconds)
    report.failed = pipeline.failed
    return report
