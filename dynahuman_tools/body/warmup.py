"""Prepare the body models once per machine: `python -m dynahuman_tools.body.warmup`.

Anny builds its model cache on first construction (~5 min, `~/.cache/anny`) and its warp
skinning kernel compiles on first use (~15 s, `~/.cache/warp`); doing both here keeps them
out of the first test or demo run. Prints one line per step with its time.
"""

from __future__ import annotations

import time

import torch


def warm_up() -> dict[str, float]:
    """Build the Anny cache and run every forward path once; returns seconds per step."""
    seconds = {}
    start = time.perf_counter()
    from .registry import load_body_model

    body = load_body_model("anny")
    seconds["build anny"] = time.perf_counter() - start

    pose = torch.zeros(2, body.num_joints, 3)
    shape = body.default_shape()[None]
    transl = torch.zeros(2, 3)
    start = time.perf_counter()
    body(pose, shape, transl)
    seconds["forward"] = time.perf_counter() - start

    start = time.perf_counter()
    with torch.no_grad():
        body.anny(body.anny_pose_parameters(pose, transl), shape)
    seconds["anny forward (warp kernel)"] = time.perf_counter() - start
    return seconds


def main() -> None:
    for step, elapsed in warm_up().items():
        print(f"{step}: {elapsed:.1f} s")
    print("body models ready")


if __name__ == "__main__":
    main()
