"""Speed of texture-space primitives on the Anny body (27,420 triangles).

Times `TexelMap.build` (R = 256, 512, 1024; JIT excluded), torch `interpolate` and
`posed_normal_map` for a batch of posed frames at 256² (forward, and forward + backward),
and EXR write/read of a 256² color + normal texture with ZIP and DWAB. Writes
`bench/results/texture_space.json`.

    PYTHONPATH=. python bench/bench_texture_space.py [--repeats 10] [--batch 8]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import repeat

from dynahuman_tools.body import load_body_model
from dynahuman_tools.body.texel_map import TexelMap
from dynahuman_tools.body.uv_maps import posed_normal_map
from dynahuman_tools.io import write_text
from dynahuman_tools.texture.exr import read_exr, write_exr

RESULTS = Path(__file__).resolve().parent / "results"


def timings(fn, repeats: int) -> dict:
    """Median, min, max wall time in ms of `repeats` calls after one warm-up call."""
    return repeat(fn, repeats, warmup=1, unit="ms")[0]


def bench_build(body, repeats: int) -> dict:
    out = {}
    for R in (256, 512, 1024):
        t = timings(lambda R=R: TexelMap.build(body.faces, body.uv, body.face_uv, R,
                                               topology_id=body.topology_id), repeats)
        tmap = TexelMap.build(body.faces, body.uv, body.face_uv, R, topology_id=body.topology_id)
        out[str(R)] = {**t, "inside": tmap.num_inside, "valid": int(tmap.valid.sum()),
                       "texels": tmap.num_texels}
    return out


def bench_maps(body, batch: int, repeats: int) -> dict:
    tmap = TexelMap.build(body.faces, body.uv, body.face_uv, 256, topology_id=body.topology_id)
    pose = 0.2 * torch.randn(batch, body.num_joints, 3, generator=torch.Generator().manual_seed(0))
    pose.requires_grad_()
    shape = body.default_shape()[None]
    transl = torch.zeros(batch, 3)

    def forward():
        with torch.no_grad():
            out = body(pose, shape, transl)
            posed_normal_map(out.vertices, body.faces, tmap, out.transforms[:, 0])

    def forward_backward():
        out = body(pose, shape, transl)
        posed_normal_map(out.vertices, body.faces, tmap, out.transforms[:, 0]).square().sum().backward()

    attr = torch.randn(batch, body.num_vertices, 3)
    return {
        "batch": batch,
        "interpolate_256_ms": timings(lambda: tmap.interpolate(attr), repeats),
        "body_plus_normal_map_256_ms": timings(forward, repeats),
        "body_plus_normal_map_256_fwd_bwd_ms": timings(forward_backward, repeats),
    }


def bench_exr(repeats: int) -> dict:
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:256, 0:256] / 256.0
    color = np.stack([0.5 + 0.5 * np.sin(7 * x), y, 0.5 + 0.4 * np.cos(9 * x * y)], -1)
    color = color + 0.02 * rng.standard_normal(color.shape)
    normal = np.stack([np.sin(3 * x), np.cos(3 * x), 0.3 * y], -1)
    out = {}
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "t.exr"
        for comp in ("zip", "dwab"):
            layers = {"color": color, "normal": normal}
            write = timings(lambda c=comp, lay=layers: write_exr(path, lay, compression=c), repeats)
            read = timings(lambda: read_exr(path), repeats)
            back = read_exr(path)
            out[comp] = {"write_ms": write, "read_ms": read, "bytes": path.stat().st_size,
                         "max_err_color": float(np.abs(back["color"] - color).max()),
                         "max_err_normal": float(np.abs(back["normal"] - normal).max())}
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--batch", type=int, default=8)
    args = ap.parse_args(argv)
    body = load_body_model("anny")
    result = {"cores": os.cpu_count(), "torch_threads": torch.get_num_threads(),
              "repeats": args.repeats, "build": bench_build(body, args.repeats),
              "maps": bench_maps(body, args.batch, args.repeats), "exr_256": bench_exr(args.repeats)}
    print(f"{'TexelMap.build':<40} {'median ms':>10} {'inside':>8} {'texels':>8}")
    for R, r in result["build"].items():
        print(f"{'  R=' + R:<40} {r['median_ms']:>10.1f} {r['inside']:>8} {r['texels']:>8}")
    for name, r in result["maps"].items():
        if isinstance(r, dict):
            print(f"{name + ' (B=' + str(args.batch) + ')':<40} {r['median_ms']:>10.1f}")
    for comp, r in result["exr_256"].items():
        print(f"{'exr ' + comp + ' write/read':<40} {r['write_ms']['median_ms']:>10.1f} "
              f"{r['read_ms']['median_ms']:>8.1f}  {r['bytes']} B, max err {r['max_err_color']:.4f}")
    write_text(RESULTS / "texture_space.json", json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
