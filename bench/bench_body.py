"""Body model forward/backward timing: ours (torch LBS) vs `anny.Anny`'s own forward.

120 frames batched with one shared shape (the tracking case). Writes `bench/results/body.json`.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import torch
from _timing import repeat

from dynahuman_tools.body import load_body_model
from dynahuman_tools.io import write_text

RESULTS = Path(__file__).resolve().parent / "results"


def _seconds(run, repeats: int) -> dict:
    """Median, min, max seconds of `repeats` calls after one warm-up call (allocations, caches)."""
    return repeat(run, repeats, warmup=1)[0]


def bench_anny(frames: int, repeats: int) -> dict:
    body = load_body_model("anny")
    generator = torch.Generator().manual_seed(0)
    pose = 0.3 * torch.randn(frames, body.num_joints, 3, generator=generator)
    shape = body.default_shape()[None]
    transl = torch.zeros(frames, 3)
    deltas = body.anny_pose_parameters(pose, transl)

    def ours():
        with torch.no_grad():
            body(pose, shape, transl)

    def ours_backward():
        trainable = pose.clone().requires_grad_()
        body(trainable, shape, transl).vertices.square().sum().backward()

    def anny_own():
        with torch.no_grad():
            body.anny(deltas, shape)

    return {
        "forward": _seconds(ours, repeats),
        "forward_backward": _seconds(ours_backward, repeats),
        "anny_forward": _seconds(anny_own, repeats),
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args(argv)
    result = {
        "cores": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "frames": args.frames,
        "repeats": args.repeats,
        "anny": bench_anny(args.frames, args.repeats),
    }
    print(f"anny, {args.frames} frames, {result['torch_threads']} threads")
    print(f"{'case':>18} {'median s':>9} {'min s':>7} {'max s':>7}")
    for case, seconds in result["anny"].items():
        print(f"{case:>18} {seconds['median_s']:>9.3f} {seconds['min_s']:>7.3f} {seconds['max_s']:>7.3f}")
    write_text(RESULTS / "body.json", json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
