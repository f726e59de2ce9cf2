"""Repeated timing shared by the benchmarks: median of repeats with min and max.

Other jobs share the machine, so a single run says little; every timing figure of
`bench/` is the median of `repeats` runs, reported beside its min and max.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

SCALE = {"s": 1.0, "ms": 1e3}


def stats(seconds: Sequence[float], unit: str = "s") -> dict:
    """{"median_<unit>", "min_<unit>", "max_<unit>", "repeats"} of wall times in seconds."""
    values = np.asarray(seconds, dtype=np.float64) * SCALE[unit]
    return {f"median_{unit}": float(np.median(values)), f"min_{unit}": float(values.min()),
            f"max_{unit}": float(values.max()), "repeats": len(values)}


def repeat(fn: Callable[[], Any], repeats: int, *, warmup: int = 0, unit: str = "s", cpu: bool = False,
           setup: Callable[[], Any] | None = None) -> tuple[dict, Any]:
    """Time `fn()` `repeats` times after `warmup` untimed calls → (stats, last return value).

    setup: called untimed before every call (e.g. a fresh copy of the input folder).
    cpu: also report the median process CPU time (all threads): it does not count
    waiting for a core, so on a shared machine it bounds the uncontended cost.
    """
    for _ in range(warmup):
        if setup is not None:
            setup()
        fn()
    wall, used, result = [], [], None
    for _ in range(repeats):
        if setup is not None:
            setup()
        c0, w0 = time.process_time(), time.perf_counter()
        result = fn()
        wall.append(time.perf_counter() - w0)
        used.append(time.process_time() - c0)
    out = stats(wall, unit)
    if cpu:
        out[f"cpu_median_{unit}"] = float(np.median(used)) * SCALE[unit]
    return out, result


def jit_stats(jit_seconds: Callable[[str | None], float], repeats: int) -> tuple[dict, dict]:
    """(cold, warm) stats of `jit_seconds(cache_dir)` (one fresh process's JIT time):
    cold with an empty numba cache per process, warm with the default cache (filled first)."""
    cold = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as folder:
            cold.append(jit_seconds(folder))
    jit_seconds(None)
    return stats(cold), stats([jit_seconds(None) for _ in range(repeats)])


def cuda_sync(fn: Callable[[], Any]) -> Callable[[], Any]:
    """`fn` followed by `torch.cuda.synchronize()`, so wall time covers the GPU work."""
    import torch

    def run():
        out = fn()
        torch.cuda.synchronize()
        return out

    return run
