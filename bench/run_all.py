"""Run every `bench/bench_*.py` and collect their results.

Each benchmark module exposes `main(argv=None) -> dict` and writes its own
`bench/results/<area>.json`; this script runs each in its own process, in name order
(one process for all of them let thread pools set up by one distort the next: the texture
timing read ~3× slower after eleven other benchmarks), and writes
`bench/results/latest.json` plus `bench/results/latest.md` (one section per benchmark).
Timing figures are medians of repeats with min/max (`bench/_timing.py`); each benchmark
lists under "notes" what it reports from a single run and why. `python bench/run_all.py
render dtg` runs only those.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import torch

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"


def _run(path: Path, args: list[str]) -> dict:
    """Run one benchmark script in its own process (thread pools and JIT caches set up by one
    benchmark must not slow down or speed up the next) and read the results it wrote."""
    subprocess.run([sys.executable, str(path), *args], check=True, cwd=HERE.parent)
    return json.loads((RESULTS / f"{path.stem.removeprefix('bench_')}.json").read_text(encoding="utf-8"))


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (Linux), else what `platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict:
    return {
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "cpu": cpu_model(),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
        "load_average_1min_at_start": round(os.getloadavg()[0], 2),
    }


def _spread(value: dict) -> tuple[str, str, set[str]] | None:
    """("median [min, max] ×n", unit, keys used) of a timing dict (`_timing.stats`), else None."""
    for unit in ("s", "ms", "ms_per_view", ""):
        tail = f"_{unit}" if unit else ""
        keys = {f"median{tail}", f"min{tail}", f"max{tail}"}
        if keys <= value.keys() and all(isinstance(value[k], (int, float)) for k in keys):
            n = value.get("repeats", value.get("n"))
            text = f"{value[f'median{tail}']:.4g} [{value[f'min{tail}']:.4g}, {value[f'max{tail}']:.4g}]"
            return text + (f" ×{n}" if n is not None else ""), unit, keys | {"repeats", "n"}
    return None


def _figures(value, prefix: str = ""):
    """(dotted key, value) for every number or short string in a nested result; a timing
    dict becomes one row, "median [min, max] ×repeats"."""
    if isinstance(value, dict):
        spread = _spread(value)
        if spread is not None:
            text, unit, used = spread
            yield f"{prefix} ({unit.replace('_', ' ')})" if unit else prefix, text
            value = {k: v for k, v in value.items() if k not in used}
        for key, item in value.items():
            yield from _figures(item, f"{prefix}.{key}" if prefix else str(key))
    elif isinstance(value, (list, tuple)) and value and all(isinstance(v, dict) for v in value):
        for i, item in enumerate(value):
            yield from _figures(item, f"{prefix}[{i}]")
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
    lines = [f"# Benchmarks ({time.strftime('%Y-%m-%d %H:%M')})", "", f"machine: {machine}", "",
             "Timings: median of repeats [min, max] unless a benchmark's notes say otherwise; "
             "`bench_wall_s` is how long the benchmark itself ran (once).", ""]
    for name, res in results["benchmarks"].items():
        lines += [f"## {name}", ""]
        notes = res.get("notes", []) if isinstance(res, dict) else []
        lines += [f"- {note}" for note in ([notes] if isinstance(notes, str) else notes)]
        lines += [""] if notes else []
        lines += ["| figure | value |", "|---|---|"]
        lines += [f"| {key} | {value} |" for key, value in _figures(res) if not key.startswith("notes")]
        lines.append("")
    return "\n".join(lines)


# Sizes `make bench` runs at where a benchmark's own defaults would take much longer: the
# DTG quality comparison trains two models (2 min each), the chain repeats `dyna run` twice,
# the tracker's fast-motion captures run at 15 and 30 fps only (all five rates: ~40 min).
ARGS = {"dtg": ["--minutes", "2"], "chain": ["--repeats", "2"], "track": ["--fast", "15,30"]}


def main(argv: list[str] | None = None) -> dict:
    sys.path[:0] = [str(HERE.parent), str(HERE)]
    only = set(argv if argv is not None else sys.argv[1:])
    results = {"machine": machine(), "benchmarks": {}}
    shared = None if os.environ.get("BENCH_CACHE") else tempfile.mkdtemp(prefix="bench-captures-")
    if shared is not None:  # captures made once for every benchmark that starts from them
        os.environ["BENCH_CACHE"] = shared
    for path in sorted(HERE.glob("bench_*.py")):
        name = path.stem.removeprefix("bench_")
        if only and name not in only:
            continue
        print(f"== {name}", flush=True)
        start = time.perf_counter()
        try:
            results["benchmarks"][name] = _run(path, list(ARGS.get(name, [])))
            results["benchmarks"][name]["bench_wall_s"] = round(time.perf_counter() - start, 1)
        except Exception:
            traceback.print_exc()
            results["benchmarks"][name] = {"error": traceback.format_exc(limit=3)}
    if shared is not None:
        shutil.rmtree(shared, ignore_errors=True)
        del os.environ["BENCH_CACHE"]
    results["machine"]["load_average_1min_at_end"] = round(os.getloadavg()[0], 2)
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
