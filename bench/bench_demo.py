"""Wall time of the whole demo (`dyna demo`), per step, and its evaluation table.

Runs `dyna demo --out <temp> --preset PRESET` once from scratch in a fresh process
(synth → `dyna run` → train GGD, static-texture GGD, DTG → dynamize the held-out subject →
eval → report; see `avatardyn_models/demo.py`) and reports the command's wall time, the
seconds of every step (`<out>/demo.json`) and the rows of the eval table
(`<out>/eval/eval.json`). One run only: the demo takes up to ~15 min on 2 cores, and its
training steps are time-budgeted, so a repeat measures the same budget again. Writes
`bench/results/demo.json`.

    PYTHONPATH=. python bench/bench_demo.py [--preset demo|test] [--out DIR] [--detector mediapipe]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from dynahuman_tools.io import write_json  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def run_demo_command(out: Path, preset: str, detector: str, workers: int) -> float:
    """Seconds `dyna demo` takes in a fresh process (imports and JIT loads included)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    command = [sys.executable, "-m", "cli.main", "demo", "--out", str(out), "--preset", preset,
               "--detector", detector, "--workers", str(workers)]
    start = time.perf_counter()
    done = subprocess.run(command, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                          text=True)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"`{' '.join(command)}` failed ({done.returncode}):\n{done.stderr[-3000:]}")
    return seconds


def eval_rows(path: Path) -> dict[str, dict]:
    """method → {metric: value} of the demo's eval table (`eval.json`)."""
    table = json.loads(path.read_text(encoding="utf-8"))
    return table["methods"]


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="demo", help="demo sizes: demo | test (a quick check)")
    parser.add_argument("--out", type=Path, default=None, help="keep the demo here (must not exist)")
    parser.add_argument("--detector", default="mediapipe")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    if args.out is not None and args.out.exists():
        parser.error(f"--out {args.out} exists: the demo resumes there, so it would not run from scratch")
    out = args.out or Path(tempfile.mkdtemp(prefix="bench-demo-")) / "demo"
    load = os.getloadavg()[0]
    wall = run_demo_command(out, args.preset, args.detector, args.workers)
    steps = json.loads((out / "demo.json").read_text(encoding="utf-8"))["seconds"]
    result = {
        "notes": ["one run from scratch (the whole demo; its training is time-budgeted): "
                  "wall and step seconds are single values, not medians"],
        "preset": args.preset,
        "detector": args.detector,
        "workers": args.workers,
        "cores": os.cpu_count(),
        "load_average_at_start": round(load, 2),
        "wall_s": round(wall, 1),
        "steps_s": steps,
        "steps_total_s": round(sum(steps.values()), 1),
        "eval": eval_rows(out / "eval" / "eval.json"),
    }
    if args.out is None:
        shutil.rmtree(out.parent, ignore_errors=True)
    print(f"dyna demo --preset {args.preset}: {wall:.1f} s wall")
    for step, seconds in steps.items():
        print(f"  {step:<30} {seconds:8.1f} s")
    for method, row in result["eval"].items():
        print(f"  {method:<30} " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                             for k, v in row.items()))
    write_json(RESULTS / "demo.json", result)
    return result


if __name__ == "__main__":
    main()
