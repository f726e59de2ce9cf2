"""Speed of the numba mesh rasterizer on the Anny body mesh (27,420 triangles) at 512².

A ring of cameras around the body at mid-height, the body's height filling 90% of the
frame. Times `rasterize` (ids, barycentrics, depth; output allocation included) for one
view on one thread and for 16 views on two threads, with and without back-face culling,
plus 16 views overwriting reused buffers (`out=`) and the JIT time of `--jit-repeats`
fresh processes (cold numba cache and warm cache). Falls back to an icosphere (20,480 faces) when
`anny` cannot be loaded. Writes `bench/results/raster.json`.

    PYTHONPATH=. python bench/bench_raster.py [--repeats 30] [--size 512] [--jit-repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from functools import partial
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import jit_stats, repeat

from dynahuman_tools.camera import look_at
from dynahuman_tools.io import write_text
from dynahuman_tools.raster import rasterize

RESULTS = Path(__file__).resolve().parent / "results"
ROOT = Path(__file__).resolve().parent.parent


def body_mesh() -> tuple[np.ndarray, np.ndarray, str]:
    """Anny's default body (Z-up) as float64 vertices and int32 faces, or an icosphere stand-in."""
    try:
        import anny

        model = anny.Anny()
        verts = model()["vertices"][0].detach().cpu().numpy().astype(np.float64)
        return verts, model.faces.cpu().numpy().astype(np.int32), "anny"
    except (ImportError, OSError, RuntimeError) as err:  # no model: still time the kernel
        import trimesh

        print(
            f"anny unavailable ({type(err).__name__}: {err}); using an icosphere", file=sys.stderr
        )
        ico = trimesh.creation.icosphere(subdivisions=5)
        verts = ico.vertices * np.array([0.25, 0.15, 0.85]) + [0, 0, 0.9]
        return verts, ico.faces.astype(np.int32), "icosphere-subdiv5"


def camera_ring(verts: np.ndarray, n: int, size: int, radius: float = 3.0):
    lo, hi = verts.min(0), verts.max(0)
    centre, height = (lo + hi) / 2, hi[2] - lo[2]
    focal = 0.9 * size * (radius - (hi[1] - lo[1]) / 2) / height
    angles = 2 * np.pi * np.arange(n) / n
    eyes = centre + radius * np.stack([np.sin(angles), -np.cos(angles), np.zeros(n)], 1)
    return [
        look_at(f"c{i}", e, centre, [0, 0, 1], focal=focal, width=size, height=size)
        for i, e in enumerate(eyes)
    ]


def timings(fn, repeats: int) -> dict:
    """Wall time (median, min, max) and process CPU time (median) of `fn` in ms.

    Other work on the machine inflates wall time; CPU time (all threads) does not
    count waiting for a core, so it bounds the uncontended cost from above.
    """
    return repeat(fn, repeats, unit="ms", cpu=True)[0]


def per_view(t: dict, views: int) -> dict:
    return {(k.replace("_ms", "_ms_per_view") if "_ms" in k else k): (v / views if "_ms" in k else v)
            for k, v in t.items()}


_JIT_SNIPPET = """
import time, numpy as np
from dynahuman_tools.camera import look_at
from dynahuman_tools.raster import rasterize, interpolate
cam = look_at("c", [0, -3, 0], [0, 0, 0], [0, 0, 1], focal=50, width=32, height=32)
v, f = np.eye(3), np.array([[0, 1, 2]])
t0 = time.perf_counter()
frags = rasterize(v, f, [cam])
interpolate(frags, f, v)
print(time.perf_counter() - t0)
"""


def jit_seconds(cache_dir: str | None) -> float:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    out = subprocess.run(
        [sys.executable, "-c", _JIT_SNIPPET], env=env, capture_output=True, text=True, check=True
    )
    return float(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--jit-repeats", type=int, default=3)
    args = ap.parse_args(argv)

    verts, faces, mesh = body_mesh()
    cams = camera_ring(verts, 16, args.size)
    jit_cold, jit_cached = jit_stats(jit_seconds, args.jit_repeats)

    res = {
        "mesh": mesh,
        "triangles": len(faces),
        "vertices": len(verts),
        "size": args.size,
        "cores": os.cpu_count(),
        "load_average_1min_at_start": os.getloadavg()[0],
        "repeats": args.repeats,
        "jit_cold_s": jit_cold,
        "jit_cached_s": jit_cached,
        "coverage": float(rasterize(verts, faces, cams).mask.mean()),
        "runs": {},
    }
    many = max(args.repeats // 3, 5)
    for cull in (False, True):
        tag = "cull" if cull else "no_cull"
        one_view = partial(rasterize, verts, faces, cams[:1], cull_backfaces=cull)
        all_views = partial(rasterize, verts, faces, cams, cull_backfaces=cull)
        numba.set_num_threads(1)
        one_view()
        res["runs"][f"1view_1thread_{tag}"] = per_view(timings(one_view, args.repeats), 1)
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        reuse = partial(all_views, out=all_views())
        res["runs"][f"16views_2threads_{tag}"] = per_view(timings(all_views, many), 16)
        res["runs"][f"16views_2threads_{tag}_reused_out"] = per_view(timings(reuse, many), 16)

    print(
        f"mesh {mesh} ({len(faces)} triangles) at {args.size}², coverage {res['coverage']:.1%}; "
        f"JIT cold {jit_cold['median_s']:.2f} s, cached {jit_cached['median_s']:.2f} s"
    )
    print(f"{'run':40s} {'median':>8s} {'min':>8s} {'max':>8s} {'cpu':>8s}  ms/view")
    keys = ("median", "min", "max", "cpu_median")
    for name, t in res["runs"].items():
        print(f"{name:40s} " + " ".join(f"{t[f'{k}_ms_per_view']:8.3f}" for k in keys))
    res["load_average_1min_at_end"] = os.getloadavg()[0]
    start, end = res["load_average_1min_at_start"], res["load_average_1min_at_end"]
    print(f"load average (1 min) {start:.1f} → {end:.1f} on {os.cpu_count()} cores")
    write_text(RESULTS / "raster.json", json.dumps(res, indent=2) + "\n")
    return res


if __name__ == "__main__":
    main()
