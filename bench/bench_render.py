"""Speed of the differentiable Gaussian renderer on CPU: forward + backward, projection included.

Two scenes on the Anny body (Z-up, rest pose, seen from the front at 2.8 m, the figure
~203 px tall at 256²): 40k texel Gaussians at 256² and 10k at 128², each Gaussian a
flat disc sitting on a body texel with an on-screen standard deviation of 0.5–1.5 px
(1–3 px across). Times the numba `cpu` backend (median/min/max of repeats; loss =
weighted sum of rgb, alpha, depth; backward to all parameters) and the pure-torch
reference (`--reference-repeats`, it is slow), in the same run. Also the JIT time of a
fresh process with a cold and with a warm numba cache (`--jit-repeats` processes each).
With a CUDA device, also the `cuda` backend (gsplat) on the same scenes, synchronized.
Other jobs may share the machine: read min beside median.
Falls back to points on a capsule man when `anny` cannot be loaded. On an overloaded
machine, OpenMP's spinning workers waste the cores: `OMP_WAIT_POLICY=PASSIVE` or
`NUMBA_NUM_THREADS=1` then give lower wall times than two spinning threads.
Writes `bench/results/render.json`.

    PYTHONPATH=. python bench/bench_render.py [--repeats 20] [--reference-repeats 3]
        [--jit-repeats 3] [--skip-reference]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import cuda_sync, jit_stats, repeat  # noqa: E402

from avatardyn_models.gaussians import CameraBatch, Gaussians, render  # noqa: E402
from dynahuman_tools.camera import look_at  # noqa: E402
from dynahuman_tools.io import write_json  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
ROOT = Path(__file__).resolve().parent.parent
DISTANCE = 2.8
FIGURE_FRACTION = 203 / 256


def surface_points(texel_resolution: int) -> tuple[np.ndarray, np.ndarray, str]:
    """Points on a human surface and their unit normals: Anny texels, else a capsule man."""
    try:
        from dynahuman_tools.body import load_body_model
        from dynahuman_tools.body.texel_map import TexelMap

        body = load_body_model("anny")
        verts = body.rest_vertices(body.default_shape()[None])[0].detach().double().numpy()
        tmap = TexelMap.for_body(body, texel_resolution)
        points = tmap.interpolate_texels(verts)
        f = tmap.faces[tmap.texel_tri]
        normals = np.cross(verts[f[:, 1]] - verts[f[:, 0]], verts[f[:, 2]] - verts[f[:, 0]])
        return points, normals, f"anny texels R={texel_resolution}"
    except (ImportError, OSError, RuntimeError) as err:
        print(f"anny unavailable ({type(err).__name__}: {err}); capsule man", file=sys.stderr)
        return _capsule_man(60000)


def _capsule_man(n: int) -> tuple[np.ndarray, np.ndarray, str]:
    rng = np.random.default_rng(0)
    # (bottom, top, radius): legs, torso, arms, head — a 1.7 m figure, Z up
    parts = [((-0.1, 0, 0), (-0.1, 0, 0.8), 0.07), ((0.1, 0, 0), (0.1, 0, 0.8), 0.07),
             ((0, 0, 0.8), (0, 0, 1.4), 0.16), ((-0.2, 0, 1.35), (-0.5, 0, 0.8), 0.05),
             ((0.2, 0, 1.35), (0.5, 0, 0.8), 0.05), ((0, 0, 1.5), (0, 0, 1.62), 0.09)]
    pick = rng.integers(0, len(parts), n)
    a, b, r = (np.array([p[i] for p in parts], dtype=float)[pick] for i in range(3))
    axis = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    ortho = np.cross(axis, rng.normal(size=(n, 3)))
    ortho /= np.linalg.norm(ortho, axis=1, keepdims=True)
    points = a + (b - a) * rng.random((n, 1)) + ortho * r[:, None]
    return points, ortho, "capsule man"


def scene(count: int, size: int, texel_resolution: int, seed: int = 0):
    """`count` disc Gaussians on the figure and a front camera; screen σ 0.5–1.5 px."""
    rng = np.random.default_rng(seed)
    points, normals, source = surface_points(texel_resolution)
    keep = rng.choice(len(points), count, replace=False)
    points, normals = points[keep], normals[keep]
    lo, hi = points.min(0), points.max(0)
    centre = (lo + hi) / 2
    eye = centre + [0, -DISTANCE, 0]
    probe = look_at("front", eye, centre, [0, 0, 1], focal=1.0, width=size, height=size)
    rows = probe.project(points)[:, 1]
    focal = FIGURE_FRACTION * size / (rows.max() - rows.min())
    cam = look_at("front", eye, centre, [0, 0, 1], focal=focal, width=size, height=size)
    depth = cam.depth(points)
    sigma_px = rng.uniform(0.5, 1.5, count)
    s = sigma_px * depth / focal
    scales = np.stack([s, s, 0.1 * s], 1)
    quats = _quats_with_z_along(normals)
    g = Gaussians(
        means=torch.tensor(points, dtype=torch.float32),
        quats=torch.tensor(quats, dtype=torch.float32),
        scales=torch.tensor(scales, dtype=torch.float32),
        opacities=torch.tensor(rng.uniform(0.3, 1.0, count), dtype=torch.float32),
        colors=torch.tensor(rng.random((count, 3)), dtype=torch.float32),
    )
    rows = cam.project(points)[:, 1]
    return g, cam, {"source": source, "figure_height_px": float(rows.max() - rows.min()),
                    "camera_distance_m": DISTANCE, "focal_px": float(focal),
                    "screen_sigma_px": [0.5, 1.5]}


def _quats_with_z_along(normals: np.ndarray) -> np.ndarray:
    """Quaternions (w, x, y, z) rotating +z onto each normal (discs lie on the surface)."""
    n = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    w = 1.0 + n[:, 2]
    q = np.stack([w, -n[:, 1], n[:, 0], np.zeros(len(n))], 1)
    q[w < 1e-6] = [0.0, 1.0, 0.0, 0.0]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def forward_backward(g: Gaussians, cams: CameraBatch, size: int, backend: str) -> None:
    params = [t.detach().clone().requires_grad_() for t in
              (g.means, g.quats, g.scales, g.opacities, g.colors)]
    out = render(Gaussians(*params), cams, size, size, backend=backend)
    loss = out.rgb.sum() + 0.5 * out.alpha.sum() + 0.1 * out.depth.sum()
    loss.backward()


def timings(fn, repeats: int) -> dict:
    """Wall time (median, min, max) and process CPU time (all threads, median) in ms.

    CPU time does not count waiting for a core, so on a shared machine it bounds the
    uncontended single-core cost; wall time on an idle machine lies between it and
    CPU time / threads.
    """
    return repeat(fn, repeats, unit="ms", cpu=True)[0]


_JIT_SNIPPET = """
import time, torch
t0 = time.perf_counter()
from avatardyn_models.gaussians import Gaussians, render
from dynahuman_tools.camera import look_at
cam = look_at("c", [0, -3, 0], [0, 0, 0], [0, 0, 1], focal=50, width=32, height=32)
p = [torch.zeros(1, 3), torch.tensor([[1.0, 0, 0, 0]]), torch.full((1, 3), 0.05),
     torch.full((1,), 0.8), torch.ones(1, 3)]
p = [x.requires_grad_() for x in p]
render(Gaussians(*p), [cam], 32, 32, backend="cpu").rgb.sum().backward()
print(time.perf_counter() - t0)
"""


def jit_seconds(cache_dir: str | None) -> float:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    out = subprocess.run([sys.executable, "-c", _JIT_SNIPPET], env=env, capture_output=True,
                         text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def measure(g: Gaussians, cams: CameraBatch, size: int, args) -> dict:
    """cpu forward+backward and forward-only timings, reference forward+backward, and the
    cuda backend's when a GPU is present."""
    forward_backward(g, cams, size, "cpu")
    out = {"cpu": timings(lambda: forward_backward(g, cams, size, "cpu"), args.repeats)}
    with torch.no_grad():
        out["cpu_forward_only"] = timings(lambda: render(g, cams, size, size, backend="cpu"),
                                          args.repeats)
    if not args.skip_reference:
        out["reference"] = timings(lambda: forward_backward(g, cams, size, "reference"),
                                   args.reference_repeats)
        out["reference_over_cpu"] = out["reference"]["median_ms"] / out["cpu"]["median_ms"]
    if torch.cuda.is_available():
        out["cuda"] = measure_cuda(g, cams, size, args.repeats)
    return out


def measure_cuda(g: Gaussians, cams: CameraBatch, size: int, repeats: int) -> dict:
    """gsplat forward+backward and forward-only on the first CUDA device (ms), or why not."""
    from dynahuman_tools.errors import DynaError

    g, cams = g.to("cuda"), cams.to("cuda")
    fwd_bwd = cuda_sync(lambda: forward_backward(g, cams, size, "cuda"))

    def forward():
        with torch.no_grad():
            return render(g, cams, size, size, backend="cuda")

    try:
        out = {"device": torch.cuda.get_device_name(0),
               "forward_backward": repeat(fwd_bwd, repeats, warmup=3, unit="ms")[0]}
    except DynaError as err:  # gsplat not installed: say so in the table, keep the CPU figures
        return {"error": str(err).splitlines()[0][:60]}
    out["forward_only"] = repeat(cuda_sync(forward), repeats, warmup=1, unit="ms")[0]
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--reference-repeats", type=int, default=3)
    ap.add_argument("--jit-repeats", type=int, default=3)
    ap.add_argument("--skip-reference", action="store_true")
    ap.add_argument("--scenes", default="40000x256,10000x128",
                    help="COUNTxSIZE,... (texel map resolution = SIZE)")
    args = ap.parse_args(argv)
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", 2)))

    jit_cold, jit_warm = jit_stats(jit_seconds, args.jit_repeats)
    res = {"notes": [f"cpu backend: {args.repeats} repeats; reference: {args.reference_repeats} (slow); "
                     f"JIT: {args.jit_repeats} fresh processes each"],
           "cores": os.cpu_count(), "torch_threads": torch.get_num_threads(),
           "numba_threads": numba.get_num_threads(),
           "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
           "load_average_1min_at_start": os.getloadavg()[0],
           "jit_cold_cache_s": jit_cold, "jit_warm_cache_s": jit_warm, "scenes": {}}
    rows = []
    goals = {(40000, 256): 50.0, (10000, 128): 12.0}
    for count, size in (tuple(int(v) for v in spec.split("x")) for spec in args.scenes.split(",")):
        goal = goals.get((count, size), float("nan"))
        g, cam, info = scene(count, size, size)
        entry = {**info, "gaussians": count, "size": size, "goal_ms": goal,
                 **measure(g, CameraBatch.from_cameras([cam]), size, args)}
        res["scenes"][f"{count // 1000}k@{size}"] = entry
        ref = entry.get("reference", {}).get("median_ms", float("nan"))
        rows.append((f"{count // 1000}k@{size}²", entry["cpu"]["median_ms"],
                     entry["cpu"]["min_ms"], entry["cpu"]["cpu_median_ms"],
                     entry["cpu_forward_only"]["median_ms"], ref, goal))
    res["load_average_1min_at_end"] = os.getloadavg()[0]
    print(f"{'scene':>10} {'fwd+bwd med':>12} {'min':>8} {'cpu-time':>9} {'fwd med':>8} "
          f"{'reference':>10} {'goal':>6}  (ms)")
    for name, med, mn, cpu, fwd, ref, goal in rows:
        print(f"{name:>10} {med:12.1f} {mn:8.1f} {cpu:9.1f} {fwd:8.1f} {ref:10.0f} {goal:6.0f}")
    for name, entry in res["scenes"].items():
        if "cuda" in entry:
            c = entry["cuda"]
            print(f"{name:>10} cuda: " + (c["error"] if "error" in c else
                  f"fwd+bwd {c['forward_backward']['median_ms']:.2f} ms, fwd {c['forward_only']['median_ms']:.2f} ms"))
    print(f"JIT: cold cache {jit_cold['median_s']:.1f} s, warm cache {jit_warm['median_s']:.2f} s; "
          f"load avg {res['load_average_1min_at_start']:.1f}")
    write_json(RESULTS / "render.json", res)
    return res


if __name__ == "__main__":
    main()
