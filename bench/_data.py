"""Synthetic captures shared by the benchmarks of one `bench/run_all.py` run.

Several benchmarks start from the same `dyna synth --preset demo` capture (about a
minute on 2 cores). A capture is fully determined by its `SynthConfig` (byte for byte),
so `run_all` makes each distinct config once, under `$BENCH_CACHE`; a benchmark run
alone makes its own. Captures are only read; datasets, which stages write, are never
shared.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from dynahuman_tools.synth import SynthConfig, synthesize

CACHE_ENV = "BENCH_CACHE"


def synth_capture(config: SynthConfig, fallback: Path) -> Path:
    """The capture of `config`: under `$BENCH_CACHE` (keyed by the config) when set,
    else at `fallback`; synthesized unless it is already there."""
    cache = os.environ.get(CACHE_ENV)
    key = hashlib.sha1(repr(config).encode()).hexdigest()[:12]
    folder = Path(cache) / f"capture-{key}" if cache else Path(fallback)
    if not (folder / "synth.json").is_file():
        synthesize(folder, config)
    return folder
