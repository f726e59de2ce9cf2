"""Run every `bench/bench_*.py` and collect their results.

Each benchmark module exposes `main(argv=None) -> dict` and writes its own
`bench/results/<area>.json`; this script runs them in name order and writes
`bench/results/latest.json` plus `bench/results/latest.md` (one section per benchmark).
"""

from __future__ import annotations

import importlib.util
import json
import os
import platform
import sys
import time
import traceback
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"


def _load(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def machine() -> dict:
    return {
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "python": platform.python_version(),
        "platform": platform.platform(),
    }


def _figures(value, prefix: str = ""):
    """(dotted key, value) for every number or short string in a nested result."""
    if isinstance(value, dict):
        for key, item in value.items():
            yield from _figures(item, f"{prefix}.{key}" if prefix else str(key))
    elif isinstance(value, (list, tuple)) and len(value) <= 8 and all(isinstance(v, (int, float)) for v in value):
        yield prefix, ", ".join(f"{v:.4g}" for v in value)
    elif isinstance(value, bool) or value is None:
        yield prefix, str(value)
    elif isinstance(value, int):
        yield prefix, str(value)
    elif isinstance(value, float):
        yield prefix, f"{value:.4g}"
    elif isinstance(value, str) and len(value) <= 60:
        yield prefix, value


def _markdown(results: dict) -> str:
    """One table per benchmark: every figure it reported (medians, min/max where it repeats)."""
    machine = ", ".join(f"{k} {v}" for k, v in results["machine"].items())
    lines = [f"# Benchmarks ({time.strftime('%Y-%m-%d %H:%M')})", "", f"machine: {machine}", ""]
    for name, res in results["benchmarks"].items():
        lines += [f"## {name}", "", "| figure | value |", "|---|---|"]
        lines += [f"| {key} | {value} |" for key, value in _figures(res)]
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    sys.path.insert(0, str(HERE.parent))
    only = set(argv if argv is not None else sys.argv[1:])
    results = {"machine": machine(), "benchmarks": {}}
    for path in sorted(HERE.glob("bench_*.py")):
        name = path.stem.removeprefix("bench_")
        if only and name not in only:
            continue
        print(f"== {name}", flush=True)
        try:
            results["benchmarks"][name] = _load(path).main([])
        except Exception:
            traceback.print_exc()
            results["benchmarks"][name] = {"error": traceback.format_exc(limit=3)}
    from dynahuman_tools.io import write_text

    write_text(RESULTS / "latest.json", json.dumps(results, indent=2, default=str) + "\n")
    write_text(RESULTS / "latest.md", _markdown(results))
    print(f"wrote {RESULTS / 'latest.json'} and latest.md")
    failed = [n for n, r in results["benchmarks"].items() if isinstance(r, dict) and "error" in r]
    if failed:
        raise SystemExit(f"benchmarks failed: {', '.join(failed)}")
    return results


if __name__ == "__main__":
    main()
