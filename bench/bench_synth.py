"""Synthetic capture timing: seconds per frame of the `demo` preset (render only, and total).

Renders the demo capture (16 cameras, 384², 60 frames by default) into a temporary folder.
"render" is rasterize + shade + composite of all views of a frame; "frame" adds encoding
and writing every file of the frame (JPEGs, PNG masks, EXR texture, PLY mesh); "total" is
the whole command including model loading, motion, cloth, cameras and atlas baking.
Writes `bench/results/synth.json`.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import numpy as np
import torch

from dynahuman_tools.io import write_text
from dynahuman_tools.synth import preset, synthesize

RESULTS = Path(__file__).resolve().parent / "results"


def _stats(seconds: list[float]) -> dict:
    return {"median": float(np.median(seconds)), "min": float(min(seconds)), "max": float(max(seconds))}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="demo")
    parser.add_argument("--frames", type=int, default=None)
    args = parser.parse_args(argv)
    config = preset(args.preset, frames=args.frames)
    with tempfile.TemporaryDirectory(prefix="bench-synth-") as tmp:
        result = synthesize(Path(tmp) / "capture", config)
    # The first frame includes the rasterizer's JIT load; per-frame stats skip it.
    steady = slice(1, None) if len(result.frames) > 1 else slice(None)
    out = {
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "preset": args.preset,
        "config": config.to_dict(),
        "render_s_per_frame": _stats(result.render_seconds[steady]),
        "frame_s_per_frame": _stats(result.frame_seconds[steady]),
        "total_s": result.total_seconds,
        "total_s_per_frame": result.total_seconds / len(result.frames),
    }
    print(f"synth {args.preset}: {config.cameras} cameras, {config.resolution}², "
          f"{len(result.frames)} frames, {out['torch_threads']} torch threads")
    print(f"{'per frame':>22} {'median s':>9} {'min s':>7} {'max s':>7}")
    for key in ("render_s_per_frame", "frame_s_per_frame"):
        s = out[key]
        print(f"{key:>22} {s['median']:>9.3f} {s['min']:>7.3f} {s['max']:>7.3f}")
    print(f"{'total':>22} {out['total_s']:>9.1f} s ({out['total_s_per_frame']:.3f} s/frame)")
    write_text(RESULTS / "synth.json", json.dumps(out, indent=2) + "\n")
    return out


if __name__ == "__main__":
    main()
