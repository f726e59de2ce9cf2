"""Synthetic capture timing: seconds per frame of the `demo` preset (render only, and total).

Renders the demo capture (16 cameras, 384², `--frames` 20 by default) `--repeats` times
into a temporary folder. "render" is rasterize + shade + composite of all views of a
frame; "frame" adds encoding and writing every file of the frame (JPEGs, PNG masks, EXR
texture, PLY mesh): median, min, max over every frame of every run except each run's
first (the rasterizer's JIT load). "total" is the whole command including model loading,
motion, cloth, cameras and atlas baking, and "setup" that minus the frames: median, min,
max over the runs. Writes `bench/results/synth.json`.

    PYTHONPATH=. python bench/bench_synth.py [--preset demo] [--frames 20] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import torch
from _timing import stats

from dynahuman_tools.io import write_text
from dynahuman_tools.synth import preset, synthesize

RESULTS = Path(__file__).resolve().parent / "results"


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="demo")
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    config = preset(args.preset, frames=args.frames)
    runs = []
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory(prefix="bench-synth-") as tmp:
            runs.append(synthesize(Path(tmp) / "capture", config, progress=False))
    # The first frame of a run includes the rasterizer's JIT load; per-frame stats skip it.
    steady = slice(1, None) if len(runs[0].frames) > 1 else slice(None)
    out = {
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "preset": args.preset,
        "frames": len(runs[0].frames),
        "config": config.to_dict(),
        "render_s_per_frame": stats([t for r in runs for t in r.render_seconds[steady]]),
        "frame_s_per_frame": stats([t for r in runs for t in r.frame_seconds[steady]]),
        "total_s": stats([r.total_seconds for r in runs]),
        "setup_s": stats([r.total_seconds - sum(r.frame_seconds) for r in runs]),
    }
    print(f"synth {args.preset}: {config.cameras} cameras, {config.resolution}², "
          f"{len(runs[0].frames)} frames × {args.repeats} runs, {out['torch_threads']} torch threads")
    print(f"{'seconds':>22} {'median':>9} {'min':>7} {'max':>7}")
    for key in ("render_s_per_frame", "frame_s_per_frame", "total_s", "setup_s"):
        s = out[key]
        print(f"{key:>22} {s['median_s']:>9.3f} {s['min_s']:>7.3f} {s['max_s']:>7.3f}")
    write_text(RESULTS / "synth.json", json.dumps(out, indent=2) + "\n")
    return out


if __name__ == "__main__":
    main()
